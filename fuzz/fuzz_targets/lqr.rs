#![no_main]
//! Fuzz target `lqr`: see ../README.md and `harness.rs`.

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    oasmc_fuzz::fuzz_one("lqr", data);
});
