# One entry for a fresh machine: `make demo` runs the main job, `make test` the tests.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test reliability lint format bench clean systemd-tools chromium tesseract

$(STAMP): pyproject.toml setup.py
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,ray,bench,view]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/cvarl demo

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

# $(call debian-tool,COMMAND,PACKAGE,WHAT): install PACKAGE from Debian when COMMAND is
# missing and we are root with apt-get; otherwise say that WHAT will skip.
define debian-tool
	@command -v $(1) >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "installing $(2) (for $(1))"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive \
	      apt-get install -y -qq --no-install-recommends $(2); \
	  else \
	    echo "$(1) not found and not root: $(3) will skip"; \
	  fi; }
endef

# tests/deploy/test_deploy_systemd.py runs systemd-analyze verify on deploy/systemd/.
# Where it is missing (a slim container) it is installed from Debian as root; otherwise
# that test skips and says why.
systemd-tools:
	$(call debian-tool,systemd-analyze,systemd,the systemd unit checks)

# tests/offboard/test_view.py screenshots cvarl view in headless Chromium. Where it is
# missing it is installed from Debian as root; otherwise that test skips and says why.
chromium:
	$(call debian-tool,chromium,chromium,the view's screenshot test)

# The same test reads the Q panel's action labels off its screenshot with tesseract's CLI.
tesseract:
	$(call debian-tool,tesseract,tesseract-ocr,the view's Q-label check)

# pytest exits 5 when it collects nothing; that is a failure here too.
# The slow tests (full-scale fault injection, load and fuzzing) are left to `make reliability`;
# their quick forms run here, and so do every bench's (tests/test_benches.py).
# Two pytest-xdist workers, one per core; loadgroup keeps the tests that share a
# module-scoped fixture on one worker (tests/conftest.py), so it is built once.
PYTEST_WORKERS ?= 2
test: lint systemd-tools chromium tesseract
	$(BIN)/python -m pytest -q -m 'not slow' -n $(PYTEST_WORKERS) --dist loadgroup

# Full-scale fault injection, load, fuzzing and security; the figures go to RELIABILITY.md.
# Two passes: the tests that may share the machine on two workers (the longest first, see
# tests/conftest.py), then those marked `alone` (the load tests) one at a time. Both run
# even when the first fails; the table is rewritten only when both pass.
RELIABILITY_OUT := runs/reliability/figures.jsonl
RELIABILITY_PYTEST := CVARL_RELIABILITY_OUT=$(CURDIR)/$(RELIABILITY_OUT) $(BIN)/python -m pytest -q
reliability: $(STAMP)
	mkdir -p runs/reliability && rm -f $(RELIABILITY_OUT)
	shared=0; $(RELIABILITY_PYTEST) -m '(slow or reliability) and not alone' \
	  -n $(PYTEST_WORKERS) --dist loadgroup --no-loadscope-reorder --durations=25 || shared=$$?; \
	$(RELIABILITY_PYTEST) -m '(slow or reliability) and alone' --durations=5 \
	  && test $$shared = 0
	$(BIN)/python tests/reliability_report.py $(RELIABILITY_OUT) RELIABILITY.md

bench: $(STAMP)
	for script in bench/[!_]*.py; do $(BIN)/python $$script || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
