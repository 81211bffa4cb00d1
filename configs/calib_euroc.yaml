# emse3 calibration, unrectified form: EuRoC MAV VI-sensor (cam0 = left, cam1 = right), from
# mav0/cam0/sensor.yaml and mav0/cam1/sensor.yaml of V1_01_easy. emse3 rectifies the pair once
# (cv2.stereoRectify, alpha = 0, zero disparity; rectified size = raw size) and remaps each frame;
# the rectified pair has f ~ 436.2 px and baseline ~ 0.1101 m.
width: 752            # raw (and rectified) image width, px
height: 480           # raw (and rectified) image height, px
rate_hz: 20           # frame rate, Hz
left:
  intrinsics: [458.654, 457.296, 367.215, 248.375]        # fx, fy, cx, cy of the raw camera, px
  distortion: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]   # radial-tangential k1, k2, p1, p2
right:
  intrinsics: [457.587, 456.134, 379.999, 255.238]        # fx, fy, cx, cy, px
  distortion: [-0.28368365, 0.07451284, -0.00010473, -3.55590700e-05]  # k1, k2, p1, p2
# Pose of the raw right camera in the raw left camera frame, 4x4 row-major, translation in m:
# p_left = T_left_right @ p_right; here inv(T_BS(cam0)) @ T_BS(cam1) from the two sensor.yaml.
T_left_right:
  - [0.999997256478, -0.00231713572328, -0.00034339312062, 0.1100741378]
  - [0.00231206719243, 0.999898048507, -0.0140906684527, -0.000156612054392]
  - [0.00037600810232, 0.0140898358467, 0.999900662638, 0.000889382785432]
  - [0, 0, 0, 1]
