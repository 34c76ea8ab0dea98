"""`mpcgen campaign`: Monte Carlo robustness campaigns on Dask (``run``) and their figures
(``figures``); ranges in campaign.toml."""
