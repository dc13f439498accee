//! excavo-hw: the excavo machine interfaces implemented for real hardware.
//!
//! It will hold the Franka Panda driver (through the Franka Control Interface), the M545 pilot-valve
//! driver over CAN and the RASSOR motor ESC driver, each behind a cargo feature, plus what every
//! driver shares: command limits, rate limiting, a command watchdog, an emergency-stop state machine
//! and recording to MCAP. With no hardware attached, each driver is tested against excavo-sim and
//! against recorded traffic.
//!
//! **Never depends on** excavo-nn, excavo-plan or excavo-rl: hardware code must not pull learning
//! code into a driver. Non-test code never unwraps (denied below).
//!
//! **Entry points:** none yet. They arrive with the excavo-hw issue; until then the crate exports
//! nothing, by design.
#![deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
