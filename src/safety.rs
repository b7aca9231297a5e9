//! The host-side safety supervisor in front of the link. Filled by issue 5; every
//! mask that reaches the link passes through it.
