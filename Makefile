# The README's two commands: `make demo` and `make test`. Both set up .venv on a fresh machine.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: setup demo test test-slow lint docs clean

setup: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt torch
	$(PY) -m pip install -q -c constraints.txt -e '.[bench,export,pva,web,test,test-interop,lint,docs]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/heron demo

# One thread per process: the suite starts servers in subprocesses, and torch's thread pools
# thrash on a 2-core machine (measured 10x slower for small fits under load).
test: $(STAMP)
	OMP_NUM_THREADS=1 $(PY) -m pytest -q

# the tests marked slow (fel73 over Channel Access, campaign smokes with the Cheetah prior, libca's minute)
test-slow: $(STAMP)
	OMP_NUM_THREADS=1 $(PY) -m pytest -q -m slow

# ruff (the rules in pyproject.toml), mypy on the packages and the import contracts; CI runs this first.
lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy
	$(VENV)/bin/lint-imports  # the layering contracts in pyproject.toml

# the documentation site (MkDocs), into site/; --strict: a warning (a broken link or anchor) fails it
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict

clean:
	rm -rf $(VENV) .pytest_cache site
