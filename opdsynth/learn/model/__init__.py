"""OpdRcnn: torchvision's Mask R-CNN with OPD's motion heads (-C: motion in the camera frame per part; -O: motion in the object frame and one extrinsic per image)."""
