# `make demo` and `make test` each create and fill .venv from a fresh clone.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast lint typecheck bench clean venv

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	# torch pinned first (the versions the train extra allows), then the rest
	$(BIN)/python -m pip install -q "torch==2.14.1" "torchvision==0.29.1"
	$(BIN)/python -m pip install -q -e ".[all]"
	# pyrender pins PyOpenGL==3.1.0, which lacks OSMesa: install it without its pins
	$(BIN)/python -m pip install -q --no-deps "pyrender==0.1.45"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/synthrgbd demo --out demo_out

# the layering contract (pyproject [tool.importlinter]), the public API's types, then the suite (the set
# schema test, the option-consistency test and the examples are part of it)
test: $(STAMP)
	$(BIN)/lint-imports
	$(MAKE) typecheck
	$(BIN)/python -m pytest -q tests

# everything but the tests marked slow (each over 5 s); target under 90 s: from a fresh clone on the
# idle 2-core AMD EPYC (AVX2), 811 tests in 53.8 s of pytest, 57.6 s for the whole target
test-fast: $(STAMP)
	$(BIN)/lint-imports
	$(BIN)/python -m pytest -q -m "not slow" tests

# C901 (complexity) is reported, not enforced: its findings are printed and do not fail the target
lint: $(STAMP)
	$(BIN)/ruff check --ignore C901 synthrgbd tests bench examples
	-$(BIN)/ruff check --select C901 --exit-zero --output-format concise synthrgbd

typecheck: $(STAMP)
	$(BIN)/mypy

bench: $(STAMP)
	for b in bench/bench_*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) demo_out
