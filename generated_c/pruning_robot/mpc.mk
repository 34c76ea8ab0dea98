# mpc.mk: build fragment of the generated MPC solver "mpc" (target host).
# Include it from your Makefile:   include path/to/mpc.mk
# It defines MPC_SRCS, MPC_INC and MPC_CFLAGS; link MPC_SRCS into your firmware.
# MPC_CFLAGS warns but does not add -Werror (a newer compiler's new warning must not break your
# build); add it yourself if you want it.  Never add -ffast-math: mpc_solver.c refuses it.
# MPC_EXAMPLE is a minimal main calling the API on one state (not part of MPC_SRCS).
MPC_DIR := $(dir $(lastword $(MAKEFILE_LIST)))
MPC_SRCS := $(MPC_DIR)mpc_solver.c $(MPC_DIR)mpc_data.c
MPC_EXAMPLE := $(MPC_DIR)mpc_example.c
MPC_INC := -I$(MPC_DIR)
MPC_TARGET := host
MPC_CC := gcc
MPC_CFLAGS := -std=c99 -Wall -Wextra -pedantic -O2
