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

# The tests run in TEST_JOBS processes (pytest-xdist), a test file to each in turn, so that one file's
# host-side work (NumPy, FFmpeg, Ray) overlaps another's; TEST_JOBS=0 runs them in this process.
# The Vulkan backend's tests run in a process of their own: Mesa's lavapipe and PoCL
# each bring an LLVM, and one process holding both aborted once (host/backends/vulkan.py).
TEST_JOBS ?= 2
test: install
	cd tests && ../$(VENV)/bin/pytest -q -p no:cacheprovider -n $(TEST_JOBS) --dist loadfile --ignore=test_vulkan.py
	cd tests && ../$(VENV)/bin/pytest -q -p no:cacheprovider test_vulkan.py

demo: install
	$(VENV)/bin/zoomcorr demo -o demo-out

bench: install
	$(VENV)/bin/zoomcorr bench

clean:
	rm -rf build *.egg-info demo-out
