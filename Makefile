# make demo : set up .venv (if needed) and run the end-to-end demo on data the project makes itself
# make test : set up .venv (if needed) and run the test suite
# Both install the exact versions of constraints.txt (the lock file the suite passes with).
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
OUT ?= demo_output

.PHONY: demo test venv clean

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

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache
