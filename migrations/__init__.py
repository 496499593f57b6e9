"""Alembic migrations of the event store's database (``forgetrace db upgrade`` runs them).

The package is installed with the code so that ``backend.store.migrate`` finds the scripts
next to it, without an ``alembic.ini`` in the working directory.
"""
