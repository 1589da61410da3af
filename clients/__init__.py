"""SEERL clients (docs/architecture.md): talk to a server, evaluate ensembles, plot runs.

- ``clients.client``: ``SeerlClient`` / ``AsyncSeerlClient`` (HTTP, JSON or msgpack) and the
  WebSocket sessions (``clients.session``: sync and asyncio); ``SeerlError`` carries the 4xx message.
- ``clients.remote``: ``RemotePolicy`` / ``BundlePolicy``, SB3-style ``predict`` over an ensemble.
- ``clients.local``: ``LocalEnsemble``, the server's /act computed in-process from a bundle.
- ``clients.envs``: rebuild and check the env of a bundle.
- ``clients.evaluate`` / ``clients.report`` / ``clients.plots``: ``seerl evaluate`` and
  ``seerl report``.

Clients import the core (``seerl``) and never the server or the trainer.
"""
