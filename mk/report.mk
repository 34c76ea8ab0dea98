# mpcgen report: the paper's experiments (Figs 3-11) through the generated C solver.
#   make report        every scenario of firmware_sim/scenarios.toml, with the OSQP cross-check ->
#                      $(OUT)/report/{report.md, report.json, trajectories.npz, figures/*.png}
#                      (~40 s of CPU on the default robot, one process)
#   make test-report   the report and scenario-physics tests (~30 s)

.PHONY: report test-report

report: $(STAMP)
	$(BIN)/mpcgen report --out $(OUT)/report

test-report: $(STAMP)
	$(BIN)/python -m pytest -q tests/test_report.py tests/test_scenarios.py
