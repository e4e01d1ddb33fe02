"""Carrying a move out: the grasp world of the box gripper or the Robotiq 2F-85 (`grasp_world`, `gripper_2f85`),
pick-and-place on CPU MuJoCo with collision counting (`physical`), and the UR5e arm of robosuite (`robosuite_env`,
`arm`). Import the modules; this package re-exports nothing."""
