"""`mpcgen campaign`: Monte Carlo robustness campaigns on Dask, one module per job.

spec (campaign.toml, validated) -> draws (sample i of seed S) -> sample (one flight in a worker)
-> cluster (Dask, progress) -> store (append-only sample log, resume) -> aggregate (statistics)
-> figures, markdown; run ties them together, command parses the CLI, replay flies one sample."""
