"""The HTTP routes, one router per concern: :mod:`.grasp` (planning) and :mod:`.meta`
(probes, models, tasks, metrics). The web viewer's router is ``service.viewer``."""
