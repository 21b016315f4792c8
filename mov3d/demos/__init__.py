"""Demonstrations on disk, in a layout modelled on RLBench's, and the safe reader of real RLBench episodes.

    DEMOS/<task>/all_variations/episodes/episode<N>/
        low_dim_obs.pkl            per frame: gripper_pose [x y z qx qy qz qw], gripper_open, misc (cameras)
        variation_descriptions.pkl ["<task description>"]
        variation_number.pkl       0
        <camera>_rgb/<i>.png       RGB
        <camera>_depth/<i>.png     depth packed in 24-bit RGB, normalised between the camera's near and far
        meta.json                  mov3d's extras: task, seed, episode, cameras, keyframe steps, success

mov3d's own pickles hold plain Python values only; any pickle is read with a restricted unpickler that
refuses every global it does not know (``rlbench.load_pickle``).
"""

from mov3d.demos.format import Episode, Frame, iter_episodes, read_episode, write_episode
from mov3d.demos.keyframes import keyframe_indices

__all__ = ["Episode", "Frame", "iter_episodes", "keyframe_indices", "read_episode", "write_episode"]
