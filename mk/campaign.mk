# Monte Carlo robustness campaigns (firmware_sim/campaign/, ranges in firmware_sim/campaign/campaign.toml).
# The same command on the same CAMPAIGN_OUT resumes a stopped campaign (samples.jsonl) or extends it.
#   make campaign                      1,000 flights of 10 s on a LocalCluster of 2 workers -> $(OUT)/campaign
#   make campaign CAMPAIGN_SAMPLES=200 CAMPAIGN_SCHEDULER=tcp://HOST:8786   on a running Dask scheduler
#   make campaign-replay SAMPLE=17     fly one sample of $(OUT)/campaign again, alone (with the OSQP check)
#   make test-campaign                 the campaign and plant tests (LocalCluster, killed worker, killed client,
#                                      lost scheduler, dask scheduler/worker; fast plant vs reference plant)

CAMPAIGN_SAMPLES ?= 1000
CAMPAIGN_SEED ?= 0
CAMPAIGN_WORKERS ?= 2
CAMPAIGN_SCHEDULER ?= local
CAMPAIGN_OUT ?= $(OUT)/campaign
SAMPLE ?= 0

.PHONY: campaign campaign-replay test-campaign

campaign: $(STAMP)
	$(BIN)/mpcgen campaign --samples $(CAMPAIGN_SAMPLES) --seed $(CAMPAIGN_SEED) --scheduler $(CAMPAIGN_SCHEDULER) \
		$(if $(filter local,$(CAMPAIGN_SCHEDULER)),--workers $(CAMPAIGN_WORKERS),) --out $(CAMPAIGN_OUT)

campaign-replay: $(STAMP)
	$(BIN)/mpcgen simulate --campaign $(CAMPAIGN_OUT)/campaign.json --sample $(SAMPLE) \
		--json $(CAMPAIGN_OUT)/sample_$(SAMPLE).json

test-campaign: $(STAMP)
	OPENBLAS_NUM_THREADS=1 $(BIN)/python -m pytest -q tests/test_campaign.py tests/test_campaign_authority.py tests/test_torque_polytope.py tests/test_plant.py
