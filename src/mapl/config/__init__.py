"""The run config: ``run`` (the typed settings of one run), ``presets`` (named compute sizes), ``methods`` (every
method's settings and defaults), ``ppo`` (RSL-RL's runner config) and ``loader`` (the one way a new run's config
is made: preset, method defaults, file, ``--set``, flags)."""
