"""`heron web`: a read-only web view of the run store, live and past (the `heron[web]` extra).

It reads the store the daemon writes (never writes it, never commands the daemon), listens on loopback
unless told otherwise, and draws its figures on the server with matplotlib, so the page loads nothing
from anywhere else.
"""
