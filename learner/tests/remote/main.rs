//! The learner with workers on other machines (zenoh on loopback): joins,
//! faults and authentication. A test binary of its own, so that these runs
//! have the process's file descriptors to themselves; the helpers are the
//! learner's shared test support.
#![cfg(feature = "remote")]

// The remote tests use a part of the shared support.
#[allow(dead_code)]
#[path = "../it/support.rs"]
mod support;

mod remote;
mod remote_auth;
