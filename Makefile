# RehabLoop: two commands on a fresh machine -> `make run` and `make test`.
# Everything they need is installed here: the virtualenv with pinned Python packages (constraints.txt), uPlot from
# npm (package-lock.json), and Debian's chromium for the browser tests.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
VENDOR := frontend_static/vendor/uplot/uPlot.iife.min.js
# the official BIDS validator (npm, pinned in package.json / package-lock.json): the BIDS export's tests run it
BIDS_VALIDATOR := node_modules/.bin/bids-validator
export PIP_DISABLE_PIP_VERSION_CHECK := 1

.PHONY: run test setup migrate bench bench-quick chromium rt-tests clean test-fast check pango

setup: $(STAMP) $(VENDOR) $(BIDS_VALIDATOR) pango

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[test]'
	touch $(STAMP)

$(VENDOR): package.json package-lock.json
	npm ci --no-audit --no-fund --loglevel=error
	mkdir -p frontend_static/vendor/uplot
	cp node_modules/uplot/dist/uPlot.iife.min.js node_modules/uplot/dist/uPlot.min.css frontend_static/vendor/uplot/
	cp node_modules/uplot/LICENSE frontend_static/vendor/uplot/LICENSE 2>/dev/null || true
	# Swagger UI for the API docs (/api/v1/docs), served from here: the docs work offline
	mkdir -p frontend_static/vendor/swagger-ui
	cp node_modules/swagger-ui-dist/swagger-ui-bundle.js node_modules/swagger-ui-dist/swagger-ui.css \
	  node_modules/swagger-ui-dist/favicon-32x32.png node_modules/swagger-ui-dist/LICENSE frontend_static/vendor/swagger-ui/
	# ReDoc (/api/v1/redoc), its standalone bundle, likewise served from here
	mkdir -p frontend_static/vendor/redoc
	cp node_modules/redoc/bundles/redoc.standalone.js node_modules/redoc/LICENSE frontend_static/vendor/redoc/

# installed with the front-end libraries (devDependencies); again when node_modules lost it
$(BIDS_VALIDATOR): package.json package-lock.json $(VENDOR)
	test -x $@ || npm ci --no-audit --no-fund --loglevel=error
	touch -c $@

# Debian's pango for WeasyPrint (the server-side PDF report, backend/services/exports/pdf_report.py)
pango:
	@ldconfig -p | grep -q 'libpangoft2-1.0.so.0' || { \
	  echo "installing Debian's pango for the PDF report"; \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libpango-1.0-0 libpangoft2-1.0-0 \
	    libharfbuzz-subset0 >/dev/null) \
	  || { echo "could not install pango (need root and the Debian mirror)"; exit 1; }; }

# Debian's Chromium for the Playwright browser tests (Playwright never downloads a browser here).
chromium:
	@command -v chromium >/dev/null 2>&1 || { \
	  echo "installing Debian chromium for the browser tests"; \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) \
	  || { echo "could not install chromium (need root and the Debian mirror)"; exit 1; }; }

# Debian's rt-tests for the benchmarks: cyclictest measures the machine's own wake-up floor beside the runner
rt-tests:
	@command -v cyclictest >/dev/null 2>&1 || { \
	  echo "installing Debian rt-tests (cyclictest) for the benchmarks"; \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq rt-tests >/dev/null) \
	  || { echo "could not install rt-tests (need root and the Debian mirror)"; exit 1; }; }

migrate: setup
	$(BIN)/rehabloop migrate

run: setup
	$(BIN)/rehabloop serve

# static checks: ruff's lint rules and mypy on the domain, the services and the simulators (pyproject.toml)
check: setup
	$(BIN)/ruff check .
	$(BIN)/mypy

# the static checks, then every test, with a throwaway PostgreSQL on loopback for the portability tests (stopped
# afterwards, pass or fail)
test: setup chromium check
	@url=$$(tests/postgres_server.sh start) || url=""; \
	REHABLOOP_TEST_POSTGRES_URL=$$url $(BIN)/python -m pytest; rc=$$?; \
	tests/postgres_server.sh stop; exit $$rc

# unit and API tests only (no browser, no slow suites): the quick loop while developing
test-fast: setup
	$(BIN)/python -m pytest -m "not slow and not browser" -q

bench: setup rt-tests
	$(BIN)/python bench/run_all.py

clean:
	rm -rf $(VENV) node_modules frontend_static/vendor test-artifacts
