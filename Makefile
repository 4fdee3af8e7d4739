# facedisk: the two commands of the README are `make demo` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.installed

.PHONY: setup system-deps demo test test-fast bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# torch is pinned (==2.13.0) in pyproject: the CPU wheel; an unpinned torch pulls CUDA builds.
	$(PY) -m pip install -q -e ".[all,test]"
	touch $(STAMP)

setup: system-deps $(STAMP)

system-deps:
	bash .ci/system-deps.sh

## The main job on the shipped sample actor (writes demo_out/).
demo: $(STAMP)
	$(VENV)/bin/facedisk demo --out demo_out --force

## The whole test suite (GUI tests run under Xvfb via pytest-xvfb).
test: setup
	QT_QPA_PLATFORM=xcb $(PY) -m pytest -q

test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow and not gui"

bench: $(STAMP)
	for b in bench/bench_*.py; do $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) demo_out .pytest_cache
