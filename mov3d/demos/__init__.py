"""Demonstrations: episodes on disk in a layout modelled on RLBench's (``format``: its one home, ``episode_dir``),
their keyframes (``keyframes``), the safe RLBench unpickler (``rlbench``), recordings imported from ROS bags
(``ros``) with the bookkeeping every importer shares (``imports``), and the bag writer (``bagfile``).
"""

from mov3d.demos.format import Episode, Frame, episode_dir, iter_episodes, read_episode, write_episode
from mov3d.demos.keyframes import keyframe_indices

__all__ = ["Episode", "Frame", "episode_dir", "iter_episodes", "keyframe_indices", "read_episode", "write_episode"]
