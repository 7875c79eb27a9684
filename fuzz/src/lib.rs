//! The fuzz crate of `oasmc`: the shared harness (`../harness.rs`, also used by
//! the main crate's `tests/fuzz_regressions.rs`) and the decoding of libFuzzer
//! bytes into its [`harness::Case`]s.

#[path = "../harness.rs"]
pub mod harness;

use arbitrary::{Arbitrary, Unstructured};
use harness::Case;

/// The fuzz targets, in `fuzz_targets/` order.
pub const TARGETS: &[&str] = &["env", "batch", "controller", "lqr", "state_bytes"];

fn decode<'a, T: Arbitrary<'a>>(data: &'a [u8]) -> Option<T> {
    T::arbitrary_take_rest(Unstructured::new(data)).ok()
}

/// What target `target` makes of the bytes `data` (`None`: not decodable, or
/// an unknown target).
pub fn case_for(target: &str, data: &[u8]) -> Option<Case> {
    Some(match target {
        "env" => Case::Env(decode(data)?),
        "batch" => Case::Batch(decode(data)?),
        "controller" => Case::Controller(decode(data)?),
        "lqr" => Case::Lqr(decode(data)?),
        "state_bytes" => Case::StateBytes(data.to_vec()),
        _ => return None,
    })
}

/// One fuzz iteration of `target` (what every `fuzz_targets/*.rs` calls).
pub fn fuzz_one(target: &str, data: &[u8]) {
    if let Some(case) = case_for(target, data) {
        let _ = harness::run(&case);
    }
}
