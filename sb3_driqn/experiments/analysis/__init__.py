"""The registered analyses of the shipped results (``results/<study>/`` holds their data and outputs only): one
module per analysis, each runnable as ``python -m sb3_driqn.experiments.analysis.<module> <results dir> ...``.

- :mod:`~sb3_driqn.experiments.analysis.table_analysis`: Tables 1 (at 0.4 and 0.2), 2 and 3;
- :mod:`~sb3_driqn.experiments.analysis.table2_exploratory`: Table 2's exploratory numbers;
- :mod:`~sb3_driqn.experiments.analysis.dro_study`: the DRO study's two settings;
- :mod:`~sb3_driqn.experiments.analysis.shared`: the QP diagnostics and the writing they share.

Their statistics are those of :mod:`sb3_driqn.experiments.stats`.
"""
