"""The deployed system: the trained networks wrapped as Drake LeafSystems (``systems``) and one
closed-loop diagram with the iiwa, the hydroelastic scene, the switcher and the diff-IK command
path, plus a one-episode runner (``diagram``). With the environments, this is the only package
where pydrake and torch meet (see ``tests/test_isolation.py`` for the rule elsewhere).
"""
