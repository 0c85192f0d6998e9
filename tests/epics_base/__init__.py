"""The daemon against a real EPICS base IOC (pythonSoftIOC), over Channel Access on loopback."""
