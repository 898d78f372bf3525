"""Case studies and the comparison pipeline that runs any of them.

- :mod:`~toolbox.studies.casestudy`: what a case study is (:class:`CaseStudy`).
- :mod:`~toolbox.studies.lattice`, :mod:`~toolbox.studies.city`: the built-in studies.
- :mod:`~toolbox.studies.settings`: the run's settings and the study they select.
- :mod:`~toolbox.studies.pipeline`: data, MFD, controllers, runs, outputs, table.
- :mod:`~toolbox.studies.sweep`: seeds x grids of settings on Dask.
- :mod:`~toolbox.studies.cli`: the ``deepc-traffic`` command.
"""
