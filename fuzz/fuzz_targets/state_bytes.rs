#![no_main]
//! Fuzz target `state_bytes`: see ../README.md and `harness.rs`.

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    oasmc_fuzz::fuzz_one("state_bytes", data);
});
