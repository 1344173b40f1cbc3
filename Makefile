# Two commands do all the set-up on a fresh machine: `make test` and `make demo`.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.deps-installed

.PHONY: test demo install bench clean

$(PY):
	$(PYTHON) -m venv $(VENV)

# Pinned dependencies, installed once (again when the pins change).
$(STAMP): requirements.txt | $(PY)
	$(PY) -m pip install -q --disable-pip-version-check -r requirements.txt
	touch $@

# The package itself is reinstalled every time, so the tests run against what
# is installed, never against the source tree.
install: $(STAMP)
	$(PY) -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation --force-reinstall .

# The Vulkan backend's tests run in a process of their own: Mesa's lavapipe and PoCL
# each bring an LLVM, and one process holding both aborted once (host/backends/vulkan.py).
test: install
	cd tests && ../$(VENV)/bin/pytest -q -p no:cacheprovider --ignore=test_vulkan.py
	cd tests && ../$(VENV)/bin/pytest -q -p no:cacheprovider test_vulkan.py

demo: install
	$(VENV)/bin/zoomcorr demo -o demo-out

bench: install
	$(VENV)/bin/zoomcorr bench

clean:
	rm -rf build *.egg-info demo-out
