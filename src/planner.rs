//! Planners over motion primitives and their transition models. Filled by issue 5;
//! it must not talk to the link or the camera.
