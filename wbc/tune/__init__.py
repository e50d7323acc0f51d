"""``wbc tune``: Optuna studies of the controller's weights and gains on a scenario (README, "wbc tune").

``space`` is the search-space file format, ``conditions`` the seeded randomised conditions of ``--robust``,
``objective`` what a trial measures, ``study`` the storage, workers, trials, results and validation, ``worker``
the worker process's entry point. It sits above ``wbc.run`` and uses nothing above it."""
