//! Capture sources, the HSV marker tracker, floor homography and pose estimation.
//! Filled by issue 4; it must not know about the simulator's state.
