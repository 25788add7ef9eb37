"""Programs for many patients on Dask: :func:`rehabplan.cohort.run.run_cohort` (its files are
in :mod:`rehabplan.io`: ``cohort_patients``, ``cohort_members``, ``cohort_table``)."""
