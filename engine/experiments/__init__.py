"""Experiments at scale: seeded trials on Dask, sweeps, results as data, reports and pictures.

trials.py    one trial: a pure function of (task file, overrides, settings, seed) -> a row
grid.py      --grid / --compute-slowdown sweeps: the Cartesian product of settings
executor.py  serial, LocalCluster or an existing scheduler; retries, Ctrl-C keeps results
results.py   rows to Parquet / CSV (and back), resume, the summary JSON
progress.py  a live bar on a terminal, plain lines off one
plan.py      a bench's trials: task files x grid points x seeds
summary.py   a bench's trials summarised per task (rates, means, intervals, the table)
report.py    `actsense report`: HTML + Markdown with the paper's tables and figures beside ours
plot.py      `actsense plot`: pictures and a GIF of one run
paper.py     the paper's published figures (Table 2, Table 3), in one place
stats.py     confidence intervals (t for means, Wilson for rates)
"""
