"""Motion: the SMPL-24 skeleton, the pose representation, motion files, placement and seams."""
