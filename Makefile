PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
DOMAINS ?= $(or $(DOMAIN),swimmer-fluid spaceship-charge)
STAMP := $(VENV)/.installed

.PHONY: install test suite test-fast coverage lint demo clean

$(STAMP): pyproject.toml
	test -d $(VENV) || $(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[all]'
	touch $(STAMP)

install: $(STAMP)

lint: install
	$(BIN)/ruff format --check .
	$(BIN)/ruff check .
	$(BIN)/mypy

# lint and the suite side by side (make -j2): mypy's half minute overlaps the suite's
# collection instead of preceding it; either failing fails `make test`.
test: install
	$(MAKE) --no-print-directory -j2 lint suite

# two xdist workers, one per core; tests/conftest.py replaces worksteal's scheduler with
# tests/scheduling.py's (whole modules per worker, longest first, by tests/durations.json):
# the subprocess servers' start-ups and waits overlap the other worker's computation; every
# test's server, port, data directory and database are its own. The slowest 40 are listed
# at the end: where the suite's time goes, from every CI run.
suite: install
	$(BIN)/pytest -q -n 2 --dist worksteal --durations=40

# the inner loop: everything not marked slow (pyproject's pytest markers). tests/integration
# is all slow (its conftest marks it), so it is not even imported; compiled test modules
# are kept between runs (assertion rewriting is a third of the collection otherwise); two
# xdist workers, one per core (these tests share nothing but their read-only inputs).
test-fast: install
	PYTHONDONTWRITEBYTECODE= $(BIN)/pytest -q -p no:schemathesis -m "not slow" --ignore=tests/integration -n 2

# line coverage of the server package by the in-process tests (every router's TestClient tests)
coverage: install
	PYTHONDONTWRITEBYTECODE= $(BIN)/pytest -q -p no:schemathesis -m "not slow" --ignore=tests/integration \
	  --cov=server --cov-report=term --cov-report=json:coverage.json

demo: install
	DOMAINS="$(DOMAINS)" PATH=$(CURDIR)/$(BIN):$$PATH bash scripts/demo.sh

clean:
	rm -rf $(VENV) pandr-data .pytest_cache .mypy_cache
