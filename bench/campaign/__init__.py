"""``fineseek campaign``: the predicted yield of controller + gain adjustment over a production
population of drives (docs/campaign.md).

Each drive of a population file (:mod:`bench.campaign.population`) gets its own emulated board
built from the drawn drive; the bench's own procedure runs on it through the XCP link
(:mod:`bench.campaign.drive`: the loop gain adjustment, the design's controller with its gain
scaled by the drive's K_c on the RAM page, the seek test scored by :mod:`bench.seek_test`), on a
Dask cluster or in this process (:mod:`bench.campaign.runner`). The per-drive table, the yield
with its confidence interval and the worst drives (:mod:`bench.campaign.results`) go to a
campaign directory with ``report.html`` (:mod:`bench.campaign.report`).

The modules import their heavy packages (numpy, pyarrow, dask) inside the functions that need
them, so that ``fineseek --help`` stays cheap.
"""
