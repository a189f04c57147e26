//! End-to-end tests: they run the `cannula` binary as a person or a script would.

// Test helpers panic on purpose: a failed step is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod analyze;
mod bench;
mod calibrate;
mod guards;
mod hostile;
mod hostile_table;
mod interop;
mod live;
mod model;
mod ndi;
mod python;
mod record;
mod recover;
mod report;
mod stream;
mod twin;
mod util;
