//! The core seed a Gymnasium seed stands for, computed here instead of in Python.
//!
//! A single env turns `reset(seed=s)` into its core RNG's seed with Gymnasium's generator:
//! `gymnasium.utils.seeding.np_random(s)` (numpy's `SeedSequence(s)` feeding a `PCG64`),
//! then `integers(0, 2**63, dtype=np.int64)`. A vector env of N sub-envs needs that for
//! `s, s + 1, ..., s + N - 1`; in Python it costs about 30 µs a seed (two seconds for 65 536
//! sub-envs). [`gymnasium_core_seed`] is the same number, bit for bit, in about 0.1 µs:
//!
//! * `SeedSequence(s)`: the seed as little-endian 32-bit words, mixed into a pool of four
//!   words (numpy's `mix_entropy`), then `generate_state(4, uint64)` (its hash of the pool);
//! * `PCG64`: the 128-bit LCG seeded with state words 0-1 and increment words 2-3 (PCG's
//!   `srandom`), output XSL-RR;
//! * `integers(0, 2**63)`: Lemire's bounded draw with range 2⁶³ − 1, which for this range is
//!   the first 64-bit output shifted right by one (the rejection threshold is zero).
//!
//! The tests compare it with numpy's own values (and the Python tests with numpy itself over
//! thousands of seeds).

const INIT_A: u32 = 0x43b0_d7e5;
const MULT_A: u32 = 0x931e_8875;
const INIT_B: u32 = 0x8b51_f9dd;
const MULT_B: u32 = 0x58f3_8ded;
const MIX_MULT_L: u32 = 0xca01_f9dd;
const MIX_MULT_R: u32 = 0x4973_f715;
const XSHIFT: u32 = 16;
const POOL_SIZE: usize = 4;
const PCG_MULT: u128 = 0x2360_ed05_1fc6_5da4_4385_df64_9fcc_f645;

fn hashmix(value: u32, hash_const: &mut u32) -> u32 {
    let mut v = value ^ *hash_const;
    *hash_const = hash_const.wrapping_mul(MULT_A);
    v = v.wrapping_mul(*hash_const);
    v ^ (v >> XSHIFT)
}

fn mix(x: u32, y: u32) -> u32 {
    let r = MIX_MULT_L
        .wrapping_mul(x)
        .wrapping_sub(MIX_MULT_R.wrapping_mul(y));
    r ^ (r >> XSHIFT)
}

/// numpy's `SeedSequence(seed).pool`.
fn pool(seed: u64) -> [u32; POOL_SIZE] {
    // The entropy words: 0 is one word, larger values as many as they need.
    let words: &[u32] = &[seed as u32, (seed >> 32) as u32];
    let entropy = if seed >> 32 == 0 { &words[..1] } else { words };
    let mut hash_const = INIT_A;
    let mut pool = [0u32; POOL_SIZE];
    for (i, p) in pool.iter_mut().enumerate() {
        *p = hashmix(entropy.get(i).copied().unwrap_or(0), &mut hash_const);
    }
    for src in 0..POOL_SIZE {
        for dst in 0..POOL_SIZE {
            if src != dst {
                let h = hashmix(pool[src], &mut hash_const);
                pool[dst] = mix(pool[dst], h);
            }
        }
    }
    // At most two entropy words, so none are left over for numpy's last loop.
    pool
}

/// numpy's `SeedSequence(seed).generate_state(4, np.uint64)`.
fn generate_state(pool: &[u32; POOL_SIZE]) -> [u64; 4] {
    let mut hash_const = INIT_B;
    let mut words = [0u32; 8];
    for (i, w) in words.iter_mut().enumerate() {
        let mut v = pool[i % POOL_SIZE] ^ hash_const;
        hash_const = hash_const.wrapping_mul(MULT_B);
        v = v.wrapping_mul(hash_const);
        *w = v ^ (v >> XSHIFT);
    }
    std::array::from_fn(|k| u64::from(words[2 * k]) | (u64::from(words[2 * k + 1]) << 32))
}

/// The first 64-bit output of numpy's `PCG64` seeded with `state` (from `generate_state`).
fn pcg64_first(state: [u64; 4]) -> u64 {
    let init_state = (u128::from(state[0]) << 64) | u128::from(state[1]);
    let init_seq = (u128::from(state[2]) << 64) | u128::from(state[3]);
    let inc = (init_seq << 1) | 1;
    let step = |s: u128| s.wrapping_mul(PCG_MULT).wrapping_add(inc);
    let s = step(step(0).wrapping_add(init_state));
    let s = step(s); // the draw advances the state, then outputs it
    let (hi, lo) = ((s >> 64) as u64, s as u64);
    (hi ^ lo).rotate_right((s >> 122) as u32)
}

/// The core seed that `reset(seed=seed)` of a single env gives its core:
/// `gymnasium.utils.seeding.np_random(seed)[0].integers(0, 2**63, dtype=np.int64)`.
pub fn gymnasium_core_seed(seed: u64) -> u64 {
    pcg64_first(generate_state(&pool(seed))) >> 1
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Values printed by numpy 2.4 / gymnasium 1.4:
    /// `np_random(s)[0].integers(0, 2**63, dtype=np.int64)`.
    #[test]
    fn matches_numpy_and_gymnasium() {
        let known: [(u64, u64); 6] = [
            (0, 5_874_934_615_388_537_135),
            (1, 4_720_721_261_117_928_063),
            (42, 7_138_484_576_005_690_180),
            (123_456_789, 255_604_904_563_013_790),
            (1 << 32, 8_206_391_887_579_712_274),
            (u64::MAX, 6_272_139_055_050_500_935),
        ];
        for (seed, want) in known {
            assert_eq!(gymnasium_core_seed(seed), want, "seed {seed}");
        }
    }

    #[test]
    fn seeds_differ_and_stay_below_two_to_the_63() {
        let mut seen = std::collections::HashSet::new();
        for s in 0..10_000 {
            let v = gymnasium_core_seed(s);
            assert!(v < 1 << 63);
            assert!(seen.insert(v));
        }
    }
}
