//! Helpers shared by the kernel tests: the crate's own test helpers
//! (`src/testing.rs`: the seeded generator, `assert_close`, the named
//! tolerances), included here so both kinds of test use one copy.
#![allow(dead_code)]

#[path = "../../src/testing.rs"]
mod testing;
pub use testing::*;
