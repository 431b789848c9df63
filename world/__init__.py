"""The road world in NumPy: scenarios and their files, human odometry, feature maps, scenario generators, the
synthetic human driver, CommonRoad import and the kinematic vehicle (the NumPy twin of ``kernels.vehicle``).
Nothing here imports Warp."""
