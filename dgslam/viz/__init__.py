"""Seeing a run: the run report (``report.py``, matplotlib) and the browser viewer (``viewer.py``, viser; imported only
when asked for, so a run without ``--viewer`` never imports viser)."""
