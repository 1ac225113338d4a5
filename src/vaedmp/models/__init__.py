"""vaedmp.models: the movement models as plain nn.Modules (no Lightning).

Build them with :func:`vaedmp.models.factory.build_model` (``family`` one of
``vaedmp.models.factory.FAMILIES``); every model implements
:class:`vaedmp.models.base.MovementModel`, those with a DMP also
:class:`vaedmp.models.base.DynamicsModel`.
Nothing is imported here, so ``import vaedmp.models`` stays free of torch until a model is built.

Modules: ``base`` (the interfaces MovementModel and DynamicsModel with the one rollout
contract, ``predict``), ``settings`` (the config parts every family composes), ``components``
(shared networks and the latent-DMP part), ``vae_dmp`` (VAE-DMP), ``ae_dmp`` (AE-DMP, ref. [5]),
``ae_dmp_twin`` (VAE-DMP without its noise, an ablation), ``vae`` (plain VAE), ``joint_dmp``
(joint-space DMP), ``vae_dmp_rhythmic`` and ``joint_dmp_rhythmic`` (the periodic DMP in the
latent and in joint space), ``promp`` (one ProMP per movement type), ``factory`` (build_model,
build_config, config_keys).
"""
