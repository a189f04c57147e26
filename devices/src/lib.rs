//! Device drivers of `cannula record`: the NDI Aurora (Combined API over a
//! serial port) and the motor encoder board (a line protocol over a serial
//! port or TCP), and the byte-level peers that emulate both for tests and demos.

pub mod aurora;
pub mod board;
pub mod emulate;
