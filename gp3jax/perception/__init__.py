"""What the robot sees and how the networks are shown it: depth views by ray casting (`sensing`), the merged
fixed-size cloud (`pointcloud`), a robot's own observation files (`observation_file`), instances from depth alone
(`segmentation`), the networks' input states P and Q (`states`) and pictures for people (`pictures`). Import the
modules; this package re-exports nothing."""
