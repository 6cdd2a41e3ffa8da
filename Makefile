# HOI Toolkit. `make demo` runs the main job, `make test` runs the tests; both create .venv first.
SHELL := /bin/bash
PY311 ?= $(shell command -v python3.11 2>/dev/null)
VENV  := .venv
PY    := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# a second Blender for the extension test: bpy 4.2 LTS (the manifest's minimum), in its own venv
VENV42  := .venv-bpy42
STAMP42 := $(VENV42)/.installed
# bpy writes to ~/.config/blender and ~/.cache unless told otherwise: keep it inside the repository.
export BLENDER_USER_RESOURCES := $(CURDIR)/.tmp/blender_user
export XDG_CACHE_HOME := $(CURDIR)/.tmp/cache
OUT ?= out/demo
JOBS ?= auto

.PHONY: venv demo test bench extension doctor clean

venv: $(STAMP)

$(STAMP): constraints.txt pyproject.toml
	@if [ -z "$(PY311)" ]; then \
	  echo "error: Python 3.11 is required (bpy 5.0.1 supports only CPython 3.11)."; \
	  echo "       Install it (e.g. 'apt install python3.11-venv' or pyenv) or pass PY311=/path/to/python3.11."; \
	  exit 1; fi
	@"$(PY311)" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' || { \
	  echo "error: $(PY311) is not Python 3.11"; exit 1; }
	@test -x $(PY) || "$(PY311)" -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e '.[all,dev]'
	@touch $(STAMP)

$(STAMP42): constraints-bpy42.txt
	@test -x $(VENV42)/bin/python || "$(PY311)" -m venv $(VENV42)
	$(VENV42)/bin/python -m pip install -q --upgrade pip
	$(VENV42)/bin/python -m pip install -q -r constraints-bpy42.txt
	@touch $(STAMP42)

demo: $(STAMP)
	$(VENV)/bin/hoi demo --out $(OUT)

test: $(STAMP) $(STAMP42)
	HOI_BPY42_PYTHON=$(CURDIR)/$(VENV42)/bin/python $(PY) -m pytest -n $(JOBS) tests

doctor: $(STAMP)
	$(VENV)/bin/hoi doctor

extension: $(STAMP)
	$(PY) tools/build_extension.py --out-dir build

bench: $(STAMP)
	@for b in bench/*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) $(VENV42) .tmp build dist out
