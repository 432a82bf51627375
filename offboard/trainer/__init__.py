"""The offboard trainer daemon: store, ingest, refit and train, sign, push and roll back.

Modules: :mod:`~cvarl.offboard.trainer.store` (SQLite), :mod:`~cvarl.offboard.trainer.keyfiles`
(the signing key pair), and the ``cvarl trainer``, ``cvarl model``, ``cvarl keys`` and
``cvarl data`` commands in :mod:`~cvarl.offboard.trainer.commands`.
"""
