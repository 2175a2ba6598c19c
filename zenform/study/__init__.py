"""`zenform sweep`: studies of the law over many runs (axes over a base scenario, three
executors, parallel points, resumable results, tables and figures); see docs/studies.md.

`spec` reads and checks a study file and expands its points, `exact`, `fast` and
`processes` are the executors, `track` the metrics every executor computes the same way,
`runner` runs the points (local cores or Dask) and appends the results, `figures` draws.
"""
