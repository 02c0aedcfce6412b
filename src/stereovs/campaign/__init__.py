"""Campaigns: thousands of servo runs from sampled start poses, summarised with confidence intervals.

* :mod:`.spec` — the campaign file (TOML) as frozen dataclasses, validated on load;
* :mod:`.sampling` — rejection sampling of start poses around the desired pose;
* :mod:`.runner` — chunks of vectorised runs on a local process pool or a Dask cluster,
  written to disk as they finish, resumable, retried once when they fail;
* :mod:`.stats` — success rates with Wilson 95 % intervals, outcome counts, medians and
  95th percentiles, success against the start rotation and translation;
* :mod:`.report` — ``summary.json``, ``runs.csv`` (or Parquet), plots, ``index.md``/``index.html``.

Quick use::

    from stereovs.campaign import spec, runner
    camp = spec.load("pbvs_laws", overrides=["runs=200"])
    result = runner.run_campaign(camp, "out/pbvs_laws")
"""
