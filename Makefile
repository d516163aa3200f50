# make demo : set up .venv (if needed) and run the end-to-end demo on data the project makes itself
# make test : set up .venv (if needed) and run the test suite
# make docs : set up .venv (if needed) and build the documentation site into site/
# Both install the exact versions of constraints.txt (the lock file the suite passes with).
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
OUT ?= demo_output

.PHONY: demo test docs venv clean

venv: $(STAMP)

# nimblephysics (the B3D reader's tests) without its dependencies: its file reader is in its compiled
# core, which needs no torch (the [b3d] extra installs nimblephysics with torch, for users)
$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[test]"
	$(BIN)/python -m pip install --quiet --no-deps nimblephysics==0.10.52.1 || echo "nimblephysics is not available here: the B3D tests will skip"
	touch $(STAMP)

demo: $(STAMP)
	MPLBACKEND=Agg $(BIN)/ddid demo --out $(OUT)

test: $(STAMP)
	MPLBACKEND=Agg $(BIN)/python -m pytest -n 2 --dist loadgroup -q tests

# the API reference and the notebooks as a static site in site/ (mkdocs + mkdocstrings, strict:
# a broken reference or docstring fails the build)
docs: $(STAMP)
	$(BIN)/mkdocs build --strict

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache site .cache
