"""Campaigns: thousands of lockstep missions, fanned out on a Dask cluster.

A campaign file (``docs/campaigns.md``) names base scenarios, fixed overrides and a
sweep; :mod:`campaign.spec` expands it, deterministically, into run specifications
keyed by a hash; :mod:`campaign.run` runs one of them inside a Dask worker;
:mod:`campaign.store` records the rows in parquet, incrementally and atomically, and
says what is done for a resume; :mod:`campaign.client` connects to the cluster and
keeps a bounded window of runs in flight.
"""
