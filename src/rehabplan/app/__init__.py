"""The clinic web application (``rehabplan serve``): patients, design jobs, reports, downloads.

A FastAPI app on one SQLAlchemy database (SQLite in the data folder by default) with users,
patients, designs and an audit log.  Design jobs queue in the database and run in worker
processes (or on a Dask scheduler) through the same public API as the command line
(:func:`rehabplan.designer.design`, :func:`rehabplan.io.outputs.write_program_outputs`,
:func:`rehabplan.robot.program.export_robot`); the app itself contains no physics.

Modules: :mod:`~rehabplan.app.db` (tables and schema versions), :mod:`~rehabplan.app.security`
(passwords, sessions, tokens), :mod:`~rehabplan.app.auth` (who is asking),
:mod:`~rehabplan.app.validation` and :mod:`~rehabplan.app.records` (what is submitted and
stored), :mod:`~rehabplan.app.store` (design folders), :mod:`~rehabplan.app.worker` (one
job), :mod:`~rehabplan.app.backends` (worker processes or Dask), :mod:`~rehabplan.app.jobs`
(the queue's dispatcher), :mod:`~rehabplan.app.api` (JSON), :mod:`~rehabplan.app.pages`
(HTML), :mod:`~rehabplan.app.server` (the app and ``serve``), :mod:`~rehabplan.app.commands`
(``serve`` and ``users`` on the command line).
"""
