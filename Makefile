# dfl: common commands. `make test` is what CI runs.
PY      := .venv/bin/python
TORCH   := torch==2.13.0
STAMP   := .venv/.installed

.PHONY: setup test demo overlays gaia nws clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	python3 -m venv .venv
	$(PY) -m pip install --quiet --upgrade pip
	# Pin torch first: the CPU wheel lies on this disk; an unpinned torch pulls a CUDA build.
	$(PY) -m pip install --quiet $(TORCH)
	$(PY) -m pip install --quiet -e '.[test,plot]'
	touch $(STAMP)

test: setup
	$(PY) -m pytest -q

overlays: setup
	$(PY) -m dfl.overlay --topology gaia
	$(PY) -m dfl.overlay --topology nws

demo: overlays

clean:
	rm -rf .venv .pytest_cache .hypothesis
