"""ROS 1 and ROS 2 bags as stereo sequences, read with ``rosbags`` (pure Python, no ROS needed).

:func:`emse3_cli.io.bags.open.open_bag` opens a ROS 1 ``.bag``, a ROS 2 bag folder
(``metadata.yaml`` + storage files) or a ROS 2 storage file on its own (``.db3`` sqlite3,
``.mcap``) and returns a :class:`~emse3_cli.io.sequence.Sequence` whose frames stream from the bag
(:class:`~emse3_cli.io.bags.frames.BagFrames`).

Topics
------
The left and right image topics (``sensor_msgs/Image`` or ``sensor_msgs/CompressedImage``) are
``left_topic`` / ``right_topic`` when given. Otherwise they are detected when that is
unambiguous: the bag holds exactly two image topics, or exactly two that have a
``sensor_msgs/CameraInfo`` topic in their namespace (``<ns>/camera_info`` for ``<ns>/image_*``,
or ``<ns>/image/compressed``'s ``<ns>/camera_info``). Which is left: the name (``left`` /
``right``, ``cam0`` / ``cam1``, ``0`` / ``1``), else the CameraInfo (the right camera's
``P[0, 3] = -f * baseline < 0``). Anything else is a one-line error listing the image topics with
their message counts.

Calibration
-----------
From the two CameraInfo topics (the first message of each; a later message that differs is
reported) unless ``calib_path`` is given. The images are taken as *rectified* when the topic
name says so (``image_rect*``) or the CameraInfo has no distortion and ``R = I``: then ``P`` is
used directly (f, cx, cy from the left ``P``, ``baseline = -(P_r[0, 3] - P_l[0, 3]) / P_r[0, 0]``).
Otherwise they are *raw* and are rectified on the fly with the CameraInfo's own ``K``, ``D``,
``R``, ``P`` (``cv2.initUndistortRectifyMap``, as ROS image_proc does; ``plumb_bob`` /
``rational_polynomial``, or ``equidistant`` with OpenCV's fisheye model).

Pairing and time
----------------
Left and right messages pair by their header stamps: each left message with the right message
nearest in stamp, when each is the other's nearest and they differ by at most ``stamp_tolerance_s``
(default :data:`~emse3_cli.io.bags.reader.STAMP_TOLERANCE_S` = 5 ms). Unpaired messages are skipped
and reported in ``Sequence.notes``. Frame times are the left header stamps, seconds.

Encodings: ``mono8``, ``mono16`` (as OpenCV reads a 16-bit PNG: the high byte), ``bgr8``,
``rgb8``, ``bgra8``, ``rgba8`` (to gray with OpenCV's weights), and compressed JPEG / PNG (decoded
by OpenCV as the folder reader decodes files). Another encoding is a one-line error naming it.

Ground truth: a pose topic (``gt_topic``: ``geometry_msgs/PoseStamped``,
``PoseWithCovarianceStamped``, ``TransformStamped``, ``nav_msgs/Odometry``), taken as the pose of
the (raw) left camera in a world frame, associated to the frames by header stamp as a TUM file
is (:func:`emse3_cli.io.groundtruth.associate`), its quaternions unit as in a TUM file
(:func:`emse3_cli.io.trajectory.unit_quaternions`); or a file (``gt_path``) as for the folders.

Streaming: one pass over the bag at opening indexes the image messages (stamps, log times) and
reads the CameraInfo and pose messages; frames are then decoded one at a time as the pipeline
asks for them, from a reader that seeks to a frame by log time. Memory does not grow with the
bag's length beyond the per-frame index (a few numbers a frame).

Modules: :mod:`~emse3_cli.io.bags.reader` (opening a bag, its errors, the message types),
:mod:`~emse3_cli.io.bags.decode` (images and poses of messages), :mod:`~emse3_cli.io.bags.topics`
(choosing the image topics), :mod:`~emse3_cli.io.bags.camera_info` (calibration from CameraInfo),
:mod:`~emse3_cli.io.bags.frames` (pairing by stamp, the streaming frame source),
:mod:`~emse3_cli.io.bags.open` (:func:`~emse3_cli.io.bags.open.open_bag`).
"""
