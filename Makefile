# accelgw: the two commands a newcomer needs are `make demo` and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install demo test lint typecheck unit test-vcan vcan-tools bench clean

install: $(STAMP)

# Idempotent: re-runs pip only when pyproject.toml changes.
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev,plots]'
	touch $(STAMP)

demo: install
	$(BIN)/accelgw demo

lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: install
	$(BIN)/mypy fdir drivers dbc gateway evaluation

# Two pytest processes side by side, one per core: the pure computation of tests/fdir and
# tests/evaluation (about two thirds of the CPU) and everything else, whose timing-dependent
# tests thereby run, as they must pass, on a machine whose cores are busy. The fdir half's
# report follows the other's; the target fails when either half fails.
#
# With WITH_VCAN=1 (what `make test` does), the SocketCAN tier (tests/vcan/run-tier.sh: a VM
# under software emulation where the kernel has no CAN) starts as soon as the other half
# ends, on the core that half leaves idle while the fdir half still runs (about 165 s longer
# in a .ci/run on the idle two-core machine; docs/testing.md); its report comes between the
# two halves', and the target also fails when it fails.
unit: install
	@$(BIN)/python -m pytest -q -p no:cacheprovider tests/fdir tests/evaluation \
		> .unit-fdir.log 2>&1 & computation=$$!; \
	$(BIN)/python -m pytest -q -p no:cacheprovider --ignore=tests/vcan --ignore=tests/fdir \
		--ignore=tests/evaluation; others=$$?; \
	vcan=0; if [ "$(WITH_VCAN)" = 1 ]; then \
		echo "== tests/vcan (the SocketCAN tier)"; tests/vcan/run-tier.sh; vcan=$$?; \
	fi; \
	wait $$computation; pure=$$?; \
	echo "== tests/fdir tests/evaluation"; cat .unit-fdir.log; rm -f .unit-fdir.log; \
	test $$others = 0 && test $$pure = 0 && test $$vcan = 0

# The vcan tier's tools first (as root they are installed; otherwise the tier says in one
# line why it did not run and how to enable it), then unit with the tier inside it.
test: VCAN_TOOLS_QUIET = 1
test: lint typecheck vcan-tools
	@$(MAKE) --no-print-directory unit WITH_VCAN=1

# The vcan tier alone. It needs SocketCAN; where the kernel lacks it, a virtme-ng VM provides it.
test-vcan: install vcan-tools
	tests/vcan/run-tier.sh

# Tools of the vcan tier: can-utils (candump, cansend: the product test's independent
# clients), and where the kernel lacks SocketCAN the VM (qemu, a distribution kernel,
# virtme-ng in its own venv). Needs root for apt-get; does nothing when everything is there.
# Under `make test` (VCAN_TOOLS_QUIET=1) it says nothing when it cannot install: the tier's own
# line then says why it did not run and how to enable it.
vcan-tools:
	@packages=""; \
	if ! command -v candump >/dev/null || ! command -v cansend >/dev/null; then \
		packages="can-utils"; \
	fi; \
	vm=1; if [ -d /sys/module/can ] || modprobe -q vcan 2>/dev/null; then vm=0; fi; \
	if [ $$vm = 1 ] && { ! command -v qemu-system-x86_64 >/dev/null || ! ls /boot/vmlinuz-* >/dev/null 2>&1; }; then \
		packages="$$packages qemu-system-x86 linux-image-amd64 busybox-static iproute2"; \
	fi; \
	if [ -n "$$packages" ]; then \
		if [ "$$(id -u)" != 0 ]; then \
			if [ "$(VCAN_TOOLS_QUIET)" != 1 ]; then \
				echo "vcan-tools: not root, so $${packages# } not installed; the vcan tier will be skipped (run 'sudo make vcan-tools' to enable it)"; \
			fi; \
			exit 0; \
		fi; \
		echo "installing $${packages# } for the vcan tier"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$packages >/dev/null; \
	fi; \
	if [ $$vm = 1 ] && ! command -v vng >/dev/null && [ ! -x .venv-vcan/bin/vng ]; then \
		$(PYTHON) -m venv .venv-vcan && .venv-vcan/bin/python -m pip install --quiet virtme-ng; \
	fi

bench: install
	$(BIN)/accelgw bench all

clean:
	rm -rf $(VENV) .venv-vcan .pytest_cache .mypy_cache .ruff_cache build *.egg-info
