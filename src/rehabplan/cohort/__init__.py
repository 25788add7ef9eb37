"""Programs for many patients on Dask: :func:`rehabplan.cohort.run.run_cohort` drives the run,
:mod:`~rehabplan.cohort.member` is one patient's job (its seed, the worker's design),
:mod:`~rehabplan.cohort.cluster` the Dask client.  The run's files are in :mod:`rehabplan.io`
(``cohort_patients``, ``cohort_members``, ``cohort_table``)."""
