# emse3 calibration, rectified form: KITTI odometry sequence 03 (gray cameras 0 and 1).
# Values from the official calib.txt of sequence 03 (P0 / P1); same as KITTI raw 2011_09_26.
f: 721.5377           # focal length of the rectified pair, px (P0[0,0] = P0[1,1])
cx: 609.5593          # principal point x, px (P0[0,2])
cy: 172.854           # principal point y, px (P0[1,2])
baseline: 0.5371506   # left-to-right optical centre distance, m: -P1[0,3] / P1[0,0] = 387.5744 / 721.5377
width: 1242           # image width, px
height: 375           # image height, px
rate_hz: 10           # frame rate, Hz (timestamps = frame / rate_hz when there is no times.txt)
