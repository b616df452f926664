"""The MJCF models of afm-twin (shipped in the wheel as ``twin.models``).

Files: ``common.xml`` (units, options, defaults), ``tube_scanner.xml``, ``cantilever.xml``
(parts) and the scenes ``stage_scene.xml`` (full stage) and ``scanner_scene.xml``.
"""
