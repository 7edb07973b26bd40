# Two entry points for a fresh machine: `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-slow lint bench reports real-path clean browser

$(BIN)/python:
	$(PY) -m venv $(VENV)

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test,lint]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/torchcap demo

# the viewer's browser test drives Debian's Chromium (installed once, as root or through sudo)
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
browser:
	@command -v chromium >/dev/null 2>&1 || { $(SUDO) apt-get update -qq && \
		DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq chromium >/dev/null; }

# two workers, one torch thread each (tests/conftest.py); a file's tests stay on one worker (module fixtures run once)
test: $(STAMP) browser
	$(BIN)/python -m pytest -q -n 2 --dist loadfile

# ruff (style, imports, likely bugs) on the package, tests and diagnostics; mypy on the package
lint: $(STAMP)
	$(BIN)/ruff check torchcap tests diagnostics
	$(BIN)/mypy

test-slow: $(STAMP) browser
	$(BIN)/python -m pytest -q -m slow

bench: $(STAMP)
	$(BIN)/torchcap bench all --out reports/bench.md

# The paper reproduced: each sweep config's results and report, recomputed from scratch into reports/<name>/.
REPORTS := table1 table1-paper-tracking table3 table3-paper-tracking arrangements objectives table4-7 conditions subjects
# sweeps with enough batches to spread over two worker processes (a local Dask cluster; the same numbers)
PARALLEL := table4-7 conditions subjects
# studio plans (torchcap plan), on two worker processes; plan3-check also measures how well the screen ranks rigs
PLANS := plan3 plan4 plan3-check
CHECKED := plan3-check
# sweeps of clips that are not in the repository (docs/motions.md says where to get them): run when downloaded
CLIPS := clip-walk:clips/cmu/07_01.amc clip-walk-mesh:clips/cmu/07_01.amc
reports: $(STAMP)
	@for name in $(REPORTS); do \
		flags=""; case " $(PARALLEL) " in *" $$name "*) flags="--workers 2";; esac; \
		rm -rf reports/$$name && \
		$(BIN)/torchcap sweep sweeps/$$name.toml --out reports/$$name --quiet $$flags || exit 1; \
	done
	@for name in $(PLANS); do \
		flags=""; case " $(CHECKED) " in *" $$name "*) flags="--check-screen 30";; esac; \
		rm -rf reports/$$name && \
		$(BIN)/torchcap plan sweeps/$$name.toml --out reports/$$name --workers 2 --quiet $$flags || exit 1; \
	done
	@for entry in $(CLIPS); do \
		name=$${entry%%:*}; clip=$${entry#*:}; \
		if [ -f $$clip ]; then rm -rf reports/$$name && \
			$(BIN)/torchcap sweep sweeps/$$name.toml --out reports/$$name --quiet --workers 2 || exit 1; \
		else echo "reports/$$name kept: $$clip is not downloaded (docs/motions.md)"; fi; \
	done
	$(MAKE) real-path

# render --images, calibrate, masks, capture on the walk, against the ideal path (docs/real-cameras.md)
real-path: $(STAMP)
	rm -rf reports/real-path && $(BIN)/python -m torchcap.report.real_path reports/real-path

clean:
	rm -rf $(VENV) torchcap-demo
