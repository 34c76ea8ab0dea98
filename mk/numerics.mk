# make test-full: the issue-10 matrix of tests/test_numerics.py (three robots x H = 10, 20 x
# seeds 0, 33 x float and double, 200 samples each, and a simulate of every scenario); `make test`
# runs a representative subset.  Tens of minutes on 2 cores.
.PHONY: test-full
test-full: $(STAMP)
	MPCGEN_TEST_FULL=1 OPENBLAS_NUM_THREADS=1 $(BIN)/python -m pytest -q tests/test_numerics.py
