"""LeRobot datasets both ways (docs/robot.md "LeRobot datasets"; docs/data-formats.md): mov3d's demonstrations
written as a LeRobotDataset v3.0 with depth (``writer``, used by ``mov3d demos generate --as-lerobot``), and a
LeRobot user's RGB-D dataset read in as mov3d episodes (``reader``, ``importer``: ``mov3d demos import DATASET``).
The format (``layout``) is written and read with pyarrow and PyAV, not lerobot (whose Python and torch versions
conflict with mov3d's); ``tests/lerobot_check.py`` checks it against lerobot 0.6.1 in its own venv."""
