"""`actsense run --view` and `actsense view RUN.jsonl`: the run in 3D in a browser, live or scrubbed.

``page.py`` draws the page (viser; the optional extra ``view``), ``feed.py`` brings it the records
(a listener on a running run, or a run log read and tailed). The run never waits for the page:
see docs/view.md.
"""
