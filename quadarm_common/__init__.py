"""Helpers that both the simulator (``sitl/``) and the ground-station tools (``gcs_tools/``) use.

Dependencies point one way: ``gcs_tools`` → ``sitl`` → ``quadarm_common`` → ``fcu``. This
package may import ``fcu`` (its mission item type and the vehicle's item checks) and never
``sitl`` or ``gcs_tools``; ``tests/contract/test_layering.py`` says so.

- :mod:`quadarm_common.files`: atomic file writes;
- :mod:`quadarm_common.missionfile`: mission files (QGC WPL 110, QGroundControl ``.plan``):
  reading with errors that name the line or item and the field, the vehicle's checks,
  writing, and the local-NED form the scripted SITL flights use.
"""
