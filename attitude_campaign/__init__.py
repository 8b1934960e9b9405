"""Monte Carlo campaigns: dispersed trials of the attitude loop, controllers side by side,
on one machine or a Dask cluster (``attitude-campaign``, docs/campaigns.md)."""
