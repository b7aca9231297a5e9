//! The serial link actor: the only owner of the port to the central board (or the
//! simulator's pty). Filled by issue 6; it must not decide what to actuate.
