# make fuzz: a longer libFuzzer run of the generated solver's C API than `make test` does
# (issue 6).  Needs clang and libclang-rt-14-dev.  FUZZ_SECONDS in total, over three solvers;
# corpora grow across runs in $(OUT)/fuzz/<solver>/corpus, findings land in .../artifacts.
FUZZ_SECONDS ?= 600

.PHONY: fuzz
fuzz: $(STAMP)
	$(BIN)/python -m firmware_sim.fuzz.run --seconds $(FUZZ_SECONDS) --out $(OUT)/fuzz
