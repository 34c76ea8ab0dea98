# mk/cross.mk: cross-compilation for the flight computer and processor-in-the-loop on QEMU.
#
#   make cross [TARGET=cortex-m4f|cortex-m7]   generate for TARGET into $(OUT)/cross/TARGET,
#       build libmpc.a + the PIL firmware (arm-none-eabi-gcc -Wall -Wextra -Werror), print the
#       flash / RAM / stack report and fail above CROSS_MAX_FLASH / _RAM / _STACK (bytes)
#   make pil [TARGET=...] [PIL_SAMPLES=50] [PIL_MODE=step|solve]   run the controller on QEMU
#       (step: mpc_step on a SIL flight's measurements, the default with [estimator]; solve:
#       mpc_solve on closed-loop states) and compare with the host float64 build; report in
#       $(OUT)/pil/TARGET.json
CROSS_MAX_FLASH ?= 131072
CROSS_MAX_RAM ?= 32768
CROSS_MAX_STACK ?= 1024
PIL_SAMPLES ?= 50
PIL_MODE ?=
CROSS_DIR = $(OUT)/cross/$(TARGET)
CROSS_BOUNDS = --max-flash $(CROSS_MAX_FLASH) --max-ram $(CROSS_MAX_RAM) --max-stack $(CROSS_MAX_STACK)
CROSS_TOOLCHAIN_CHECK = command -v arm-none-eabi-gcc >/dev/null 2>&1 || { echo "make: arm-none-eabi-gcc not found: install the Debian packages gcc-arm-none-eabi libnewlib-arm-none-eabi"; exit 1; }
PIL_QEMU_CHECK = command -v qemu-system-arm >/dev/null 2>&1 || { echo "make: qemu-system-arm not found: install the Debian package qemu-system-arm"; exit 1; }

.PHONY: cross pil

cross: $(STAMP)
	@$(CROSS_TOOLCHAIN_CHECK)
	$(BIN)/python -m firmware_sim.pil.cross --target $(TARGET) --out $(CROSS_DIR) $(CROSS_BOUNDS) \
		--json $(CROSS_DIR)/size_report.json

pil: $(STAMP)
	@$(CROSS_TOOLCHAIN_CHECK)
	@$(PIL_QEMU_CHECK)
	$(BIN)/mpcgen pil --target $(TARGET) $(if $(PIL_MODE),--mode $(PIL_MODE)) --samples $(PIL_SAMPLES) $(CROSS_BOUNDS) \
		--build-dir $(OUT)/pil/$(TARGET) --json $(OUT)/pil/$(TARGET).json

# make target-costs [TARGET_COSTS_ARGS="--target cortex-m4f --horizons 10,20,30"]: measure the
# solver's instructions on every emulated board (PIL, QEMU -icount) at a few horizons, on the
# shipped robot and the test robots (one fit, so its margin covers all three), fit
# instructions = fixed(H) + per_iteration(H) x iterations + per_pass(H) x polish passes and rewrite
# the cost tables of codegen/targets.toml (the generator derives MPC_MAX_ITER from them; generate
# never measures).
TARGET_COSTS_ARGS ?=
TARGET_COSTS_ROBOTS ?= tests/robots/heavy_saw.toml tests/robots/light_agile.toml
.PHONY: target-costs
target-costs: $(STAMP)
	@$(CROSS_TOOLCHAIN_CHECK)
	@$(PIL_QEMU_CHECK)
	OPENBLAS_NUM_THREADS=1 $(BIN)/python -m firmware_sim.pil.costs $(foreach r,$(TARGET_COSTS_ROBOTS),--also-robot $(r)) $(TARGET_COSTS_ARGS)
