"""Robot demonstrations recorded as ROS bags -> episodes (``mov3d demos import``, ``mov3d predict``).

A recording is a ROS 1 ``.bag`` file or a ROS 2 bag folder (sqlite3 or MCAP), read through rosbags (pure Python, no
ROS install; ``pip install 'mov3d[robot]'``). It holds

    colour      ``color_topic``  sensor_msgs/Image rgb8, bgr8, rgba8, bgra8, mono8, or sensor_msgs/CompressedImage
                (JPEG/PNG; on ``color_topic`` itself or, when that topic is absent, on ``color_topic + "/compressed"``,
                image_transport's name)
    depth       ``depth_topic``  sensor_msgs/Image 16UC1 millimetres or 32FC1 metres (``depth_scale``: metres per
                unit for other units); 0, NaN, inf = no reading, stored as 0. Aligned to the colour camera
                (realsense2_camera's ``aligned_depth_to_color``): the size camera_info says.
    intrinsics  ``info_topic``   sensor_msgs/CameraInfo: K (the first message's; distortion is not undone) and
                ``header.frame_id``, the camera's optical frame (x right, y down, z forward)
    poses       /tf, /tf_static  tf2_msgs/TFMessage
    gripper     ``/joint_states`` (sensor_msgs/JointState) or ``gripper_topic`` (std_msgs Bool/Float32/Float64)

Defaults (``ImportOptions``) are realsense2_camera's ROS 2 topics and the ROS-Industrial frame names (``base_link``,
``tool0``; a Franka's tool frame is ``panda_hand``). The robot's base frame is the episode's world frame. One module
per concept:

    messages     the bag reader, header stamps, frame names, colour and depth decoding
    tf           ``TfBuffer``: static edges and interpolated dynamic ones, chains either way through the tree
    calibration  hand-eye calibration files (a 4 x 4 matrix, mov3d's JSON/YAML, easy_handeye's two layouts,
                 easy_handeye2's ``.calib``) and placing the camera with them
    gripper      open/closed from noisy readings: hysteresis, an idle gripper as one state
    scan         pass 1: stamps, tf, camera_info, the gripper signal; pairing colour and depth by header stamp
    options      ``ImportOptions``
    importer     pass 2 and the episode; ``import_recordings`` (with ``mov3d.demos.imports``' resume and failure
                 bookkeeping), ``read_frame`` for ``mov3d predict``

Bad input: a missing topic or frame, or a calibration file that does not read, is a ``Mov3dError`` naming it and what
the recording (or the file) has — the CLI exits 2 in one line; a recording that does not read (truncated, corrupt) or
has no usable frame is a row of ``OUT/failures.parquet`` and the other recordings are still imported.
"""

from mov3d.demos.ros.calibration import Calibration, load_calibration, place_camera
from mov3d.demos.ros.gripper import GripperStates, gripper_states
from mov3d.demos.ros.importer import RecordingFrame, import_recordings, read_frame
from mov3d.demos.ros.options import ImportOptions
from mov3d.demos.ros.scan import pair_stamps
from mov3d.demos.ros.tf import TfBuffer

__all__ = ["Calibration", "GripperStates", "ImportOptions", "RecordingFrame", "TfBuffer", "gripper_states",
           "import_recordings", "load_calibration", "pair_stamps", "place_camera", "read_frame"]
