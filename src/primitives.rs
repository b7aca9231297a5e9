//! The motion-primitive library (timed, leased SMA masks) and the executor that plays
//! it. Filled by issues 3 and 5; it must not bypass the safety supervisor.
