"""Stations: the simulated world of a scenario (``station``), the skill chain on top
(``chain``), one ``simulate`` for every scenario, and what a run is measured by
(``results``); the scenario schema (``scenario``), the scene's models (``panda``,
``vision_scene``) and Meshcat drawing (``visualization``, ``safety_map``)."""
