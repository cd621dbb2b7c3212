# SLAM node parameters for 180 deg SICK LMS-class lidars (the CARMEN logs: Intel Research Lab etc.).
base_frame: base_link
