"""Training the controllers; each module is also a command (``python -m train.NAME``).

* :mod:`train.bc`: behaviour cloning of a G&CNet on an expert dataset (``--hold-labels`` for the hold phase).
* :mod:`train.hold_labels`: the hover regulator's labels near the target.
* :mod:`train.gcnet_dagger`: DAgger rounds for a G&CNet, labelled by the real expert.
* :mod:`train.imitation_il`, :mod:`train.imitation_data`: the ``imitation`` library's BC and DAgger.
* :mod:`train.rl`: SB3 PPO and SAC on the environment.
* :mod:`train.recipe`: ``python -m train.recipe recipes/NAME.toml`` replays a shipped model.

Importing this package imports none of them (they need torch).
"""

__all__: list[str] = []
