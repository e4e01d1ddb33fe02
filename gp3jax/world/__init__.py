"""The ground truth of a shelf: scene sampling (`scenes`), the gripper and viewpoint geometry (`geometry`), the
MuJoCo model of a scene (`model`) and exact geometric answers from it (`oracle`). Import the modules; this package
re-exports nothing."""
