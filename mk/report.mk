# mpcgen report: the paper's experiments (Figs 3-11) through the generated C solver (firmware_sim/report/).
#   make report        every scenario of firmware_sim/scenarios.toml, with the OSQP cross-check ->
#                      $(OUT)/report/{report.md, report.json, trajectories.npz, figures/*.png}
#                      (~40 s of CPU on the default robot, one process)
#                      REPORT_ARGS="--solver generated_c/pruning_robot" flies a generated folder as it is
#   make test-report   the report and scenario-physics tests (~60 s)

.PHONY: report test-report
REPORT_ARGS ?=

report: $(STAMP)
	$(BIN)/mpcgen report --out $(OUT)/report $(REPORT_ARGS)

test-report: $(STAMP)
	$(BIN)/python -m pytest -q tests/test_report.py tests/test_scenarios.py
