# Two commands do all set-up on a fresh machine: `make reproduce` and `make test`.
VENV   ?= .venv
PYTHON ?= python3
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: reproduce test sweep browser bench lab clean-venv

$(STAMP): environment.txt pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r environment.txt
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	$(PY) -m ipykernel install --sys-prefix --name python3 >/dev/null
	@touch $(STAMP)

## regenerate every figure and metrics.json in results/ (headless, papermill)
reproduce: $(STAMP)
	$(PY) -m vsrlib reproduce --jobs 2

## run the test suite (unit tests, quick-mode notebook tests, JupyterLab in headless Chromium)
test: $(STAMP) browser
	VSR_REQUIRE_BROWSER=1 $(PY) -m pytest

## the study's sweep (scene x seed x noise x mode) on dask.distributed into results/sweep/<name>/;
## resumable (finished tasks are skipped). SWEEP: the sweep file; SWEEP_ARGS: e.g. --scheduler tcp://host:8786
SWEEP      ?= sweeps/gallery.toml
SWEEP_ARGS ?=
sweep: $(STAMP)
	$(PY) -m vsrlib sweep $(SWEEP) $(SWEEP_ARGS)

## Debian's Chromium and its WebDriver for tests/test_lab_browser.py, installed when missing
SUDO := $(if $(filter 0,$(shell id -u)),,sudo)
browser:
	@command -v chromium >/dev/null && command -v chromedriver >/dev/null || { \
	  $(SUDO) apt-get update -qq && \
	  $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
	    chromium chromium-driver; }

## timing tables (not part of the tests)
bench: $(STAMP)
	$(PY) benchmarks/run_all.py

## open the notebooks in JupyterLab (kernels start in notebooks/; the notebooks take their
## paths from the repository root); LAB_ARGS: more options, e.g. LAB_ARGS="--no-browser --port=8899"
LAB_ARGS ?=
lab: $(STAMP)
	$(VENV)/bin/jupyter lab notebooks/ $(if $(filter 0,$(shell id -u)),--allow-root) $(LAB_ARGS)

clean-venv:
	rm -rf $(VENV)
