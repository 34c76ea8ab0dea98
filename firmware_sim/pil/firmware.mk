# firmware.mk: cross-compile a generated solver (prefix mpc) into a static library and the
# bare-metal PIL test firmware for QEMU's MPS2 boards.  Driven by firmware_sim/pil/cross.py
# (`make cross`, `mpcgen pil`); usable alone:
#
#   make -f firmware_sim/pil/firmware.mk SOLVER=out/solver BUILD=out/build LDSCRIPT=mps2-an386.ld
#
# SOLVER   folder written by `mpcgen generate --target cortex-m4f|cortex-m7` (its mpc.mk gives
#          MPC_CC and MPC_CFLAGS: -std=c99 -Wall -Wextra -pedantic and the target's flags)
# WERROR   added to every compile (default -Werror: the project's own builds fail on any warning;
#          the generated mpc.mk leaves that choice to the integrator)
# BUILD    output folder: libmpc.a, pil_firmware.elf, the map file, .su / .ci stack files
# LDSCRIPT mps2-an386.ld (Cortex-M4F) or mps2-an500.ld (Cortex-M7), in this folder
PIL_DIR := $(patsubst %/,%,$(dir $(lastword $(MAKEFILE_LIST))))

ifeq ($(SOLVER),)
$(error SOLVER= (the generated solver folder) is required)
endif
ifeq ($(BUILD),)
$(error BUILD= (the output folder) is required)
endif
LDSCRIPT ?= mps2-an386.ld

include $(SOLVER)/mpc.mk
WERROR ?= -Werror

CC := $(MPC_CC)
AR := $(patsubst %gcc,%ar,$(MPC_CC))
# The solver exactly as a user builds it from mpc.mk, plus per-function sections (so the
# linker drops what is unused) and the stack-usage and call-graph files for the size report.
SOLVER_CFLAGS := $(MPC_CFLAGS) $(WERROR) -ffunction-sections -fdata-sections -fstack-usage -fcallgraph-info=su
# The firmware around it: the same target flags and warnings.
FIRMWARE_CFLAGS := $(MPC_CFLAGS) $(WERROR) -ffunction-sections -fdata-sections $(MPC_INC)
LDFLAGS := $(MPC_CFLAGS) -nostartfiles --specs=nano.specs -T $(LDSCRIPT) -L$(PIL_DIR) \
           -Wl,--gc-sections -Wl,-Map=$(BUILD)/pil_firmware.map

SOLVER_OBJS := $(patsubst $(MPC_DIR)%.c,$(BUILD)/solver/%.o,$(MPC_SRCS))
FIRMWARE_OBJS := $(BUILD)/pil/startup.o $(BUILD)/pil/pil_asm.o $(BUILD)/pil/pil_target.o \
                 $(BUILD)/pil/pil_main.o

.PHONY: all
all: $(BUILD)/libmpc.a $(BUILD)/pil_firmware.elf

$(BUILD)/solver/%.o: $(MPC_DIR)%.c $(SOLVER)/mpc.mk
	@mkdir -p $(dir $@)
	$(CC) $(SOLVER_CFLAGS) $(MPC_INC) -MMD -MP -c $< -o $@

$(BUILD)/libmpc.a: $(SOLVER_OBJS)
	@rm -f $@
	$(AR) rcs $@ $^

$(BUILD)/pil/%.o: $(PIL_DIR)/%.c $(SOLVER)/mpc.mk
	@mkdir -p $(dir $@)
	$(CC) $(FIRMWARE_CFLAGS) -MMD -MP -c $< -o $@

$(BUILD)/pil/%.o: $(PIL_DIR)/%.S
	@mkdir -p $(dir $@)
	$(CC) $(MPC_CFLAGS) $(WERROR) -c $< -o $@

$(BUILD)/pil_firmware.elf: $(FIRMWARE_OBJS) $(BUILD)/libmpc.a $(PIL_DIR)/$(LDSCRIPT) $(PIL_DIR)/pil_sections.ld
	$(CC) $(LDFLAGS) $(FIRMWARE_OBJS) -L$(BUILD) -lmpc -lc -lgcc -o $@

-include $(SOLVER_OBJS:.o=.d) $(FIRMWARE_OBJS:.o=.d)
