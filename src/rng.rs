//! [`ChaCha8`]: the episode RNG, `rand_chacha::ChaCha8Rng`'s stream in 120 bytes.
//!
//! `rand_chacha` buffers four ChaCha blocks (64 words, 256 bytes) per generator, so an env's
//! two generators were three quarters of its memory, and at N = 65 536 sub-envs most of a
//! batch's working set. This generator keeps one block (16 words) and produces the same
//! words in the same order: ChaCha with 8 rounds, a 64-bit block counter (state words 12-13)
//! and a 64-bit stream id (words 14-15), `next_u64` = two consecutive words, low first.
//! Seeding (`seed_from_u64`), `set_stream`, `get_word_pos` / `set_word_pos` and the serde
//! form (`seed`, `stream`, `word_pos`) are `ChaCha8Rng`'s, so stored states are unchanged.
//! The tests compare it with `rand_chacha` word for word.

use core::convert::Infallible;

use rand::{SeedableRng, TryRng};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

const BLOCK_WORDS: usize = 16;
const CONSTANTS: [u32; 4] = [0x6170_7865, 0x3320_646e, 0x7962_2d32, 0x6b20_6574];

/// A draw uniform in `[lo, hi]`: `lo·(1 − w) + hi·w` with `w` uniform in `[0, 1)`,
/// which cannot overflow for any finite range (the reset's one formula for the
/// initial state, the randomized parameters and a random sine's draws).
#[inline]
pub(crate) fn uniform<R: rand::Rng + ?Sized>(rng: &mut R, lo: f64, hi: f64) -> f64 {
    let w = rand::RngExt::random::<f64>(rng);
    lo * (1.0 - w) + hi * w
}

/// ChaCha8 with a one-block buffer; the stream of `rand_chacha::ChaCha8Rng` (module docs).
#[derive(Clone)]
pub struct ChaCha8 {
    key: [u32; 8],
    /// The block the next refill generates.
    counter: u64,
    stream: u64,
    buf: [u32; BLOCK_WORDS],
    /// The next word of `buf` to hand out; `BLOCK_WORDS` when `buf` is used up (or empty).
    index: u8,
}

#[inline(always)]
fn quarter(x: &mut [u32; 16], a: usize, b: usize, c: usize, d: usize) {
    x[a] = x[a].wrapping_add(x[b]);
    x[d] = (x[d] ^ x[a]).rotate_left(16);
    x[c] = x[c].wrapping_add(x[d]);
    x[b] = (x[b] ^ x[c]).rotate_left(12);
    x[a] = x[a].wrapping_add(x[b]);
    x[d] = (x[d] ^ x[a]).rotate_left(8);
    x[c] = x[c].wrapping_add(x[d]);
    x[b] = (x[b] ^ x[c]).rotate_left(7);
}

/// The ChaCha8 block of the state `init`: 8 rounds, then `init` added.
#[cfg_attr(target_arch = "x86_64", allow(dead_code))] // (the tests compare it with `block`)
fn block_scalar(init: &[u32; 16]) -> [u32; 16] {
    let mut x = *init;
    for _ in 0..4 {
        quarter(&mut x, 0, 4, 8, 12);
        quarter(&mut x, 1, 5, 9, 13);
        quarter(&mut x, 2, 6, 10, 14);
        quarter(&mut x, 3, 7, 11, 15);
        quarter(&mut x, 0, 5, 10, 15);
        quarter(&mut x, 1, 6, 11, 12);
        quarter(&mut x, 2, 7, 8, 13);
        quarter(&mut x, 3, 4, 9, 14);
    }
    std::array::from_fn(|i| x[i].wrapping_add(init[i]))
}

/// [`block_scalar`] with the state's four rows in SSE2 registers (part of the x86-64
/// baseline): the column quarter rounds run as one, the diagonal ones after rotating
/// rows b, c, d by one, two and three words. The same additions, xors and rotations
/// word for word, so the same block, about three times faster (a reset of a batch's
/// sub-env draws most of a block).
#[cfg(target_arch = "x86_64")]
#[inline]
fn block(init: &[u32; 16]) -> [u32; 16] {
    use std::arch::x86_64::{
        __m128i, _mm_add_epi32, _mm_loadu_si128, _mm_or_si128, _mm_shuffle_epi32, _mm_slli_epi32,
        _mm_srli_epi32, _mm_storeu_si128, _mm_xor_si128,
    };
    macro_rules! rotl {
        ($x:expr, $n:literal) => {
            _mm_or_si128(_mm_slli_epi32::<$n>($x), _mm_srli_epi32::<{ 32 - $n }>($x))
        };
    }
    let mut out = [0u32; 16];
    // SAFETY: SSE2 is part of the x86-64 baseline; `init` and `out` hold 16 words each,
    // four unaligned 128-bit loads and stores.
    unsafe {
        let p = init.as_ptr().cast::<__m128i>();
        let rows = [0, 1, 2, 3].map(|r| _mm_loadu_si128(p.add(r)));
        let [mut a, mut b, mut c, mut d] = rows;
        macro_rules! quarter_rows {
            () => {
                a = _mm_add_epi32(a, b);
                d = rotl!(_mm_xor_si128(d, a), 16);
                c = _mm_add_epi32(c, d);
                b = rotl!(_mm_xor_si128(b, c), 12);
                a = _mm_add_epi32(a, b);
                d = rotl!(_mm_xor_si128(d, a), 8);
                c = _mm_add_epi32(c, d);
                b = rotl!(_mm_xor_si128(b, c), 7);
            };
        }
        for _ in 0..4 {
            quarter_rows!();
            b = _mm_shuffle_epi32::<0b00_11_10_01>(b); // (b1, b2, b3, b0)
            c = _mm_shuffle_epi32::<0b01_00_11_10>(c); // (c2, c3, c0, c1)
            d = _mm_shuffle_epi32::<0b10_01_00_11>(d); // (d3, d0, d1, d2)
            quarter_rows!();
            b = _mm_shuffle_epi32::<0b10_01_00_11>(b);
            c = _mm_shuffle_epi32::<0b01_00_11_10>(c);
            d = _mm_shuffle_epi32::<0b00_11_10_01>(d);
        }
        let q = out.as_mut_ptr().cast::<__m128i>();
        for (r, v) in [a, b, c, d].into_iter().enumerate() {
            _mm_storeu_si128(q.add(r), _mm_add_epi32(v, rows[r]));
        }
    }
    out
}

#[cfg(not(target_arch = "x86_64"))]
#[inline]
fn block(init: &[u32; 16]) -> [u32; 16] {
    block_scalar(init)
}

impl ChaCha8 {
    /// Not inlined: a draw is then a load and a compare, small enough to inline
    /// into its caller, and the block (needed once every sixteen words) a call.
    #[inline(never)]
    fn refill(&mut self) {
        let mut init = [0u32; 16];
        init[..4].copy_from_slice(&CONSTANTS);
        init[4..12].copy_from_slice(&self.key);
        init[12] = self.counter as u32;
        init[13] = (self.counter >> 32) as u32;
        init[14] = self.stream as u32;
        init[15] = (self.stream >> 32) as u32;
        self.buf = block(&init);
        self.counter = self.counter.wrapping_add(1);
    }

    #[inline]
    fn next_word(&mut self) -> u32 {
        if usize::from(self.index) >= BLOCK_WORDS {
            self.refill();
            self.index = 0;
        }
        let w = self.buf[usize::from(self.index)];
        self.index += 1;
        w
    }

    /// The stream position in words (`ChaCha8Rng::get_word_pos`).
    pub fn get_word_pos(&self) -> u128 {
        let offset = usize::from(self.index) % BLOCK_WORDS; // 0 when the buffer is used up
        let block = if offset != 0 {
            self.counter.wrapping_sub(1)
        } else {
            self.counter
        };
        u128::from(block) * BLOCK_WORDS as u128 + offset as u128
    }

    /// Seeks to word `pos` (`ChaCha8Rng::set_word_pos`: the block counter takes the low 64
    /// bits of `pos / 16`).
    pub fn set_word_pos(&mut self, pos: u128) {
        self.counter = (pos / BLOCK_WORDS as u128) as u64;
        let skip = (pos % BLOCK_WORDS as u128) as u8;
        if skip == 0 {
            self.index = BLOCK_WORDS as u8;
        } else {
            self.refill();
            self.index = skip;
        }
    }

    /// Selects the stream (`ChaCha8Rng::set_stream`), keeping the word position.
    pub fn set_stream(&mut self, stream: u64) {
        self.stream = stream;
        if usize::from(self.index) % BLOCK_WORDS != 0 {
            let pos = self.get_word_pos();
            self.set_word_pos(pos);
        }
    }

    /// The stream id.
    pub fn get_stream(&self) -> u64 {
        self.stream
    }

    /// The 32-byte seed.
    pub fn get_seed(&self) -> [u8; 32] {
        let mut seed = [0u8; 32];
        for (chunk, w) in seed.chunks_exact_mut(4).zip(self.key) {
            chunk.copy_from_slice(&w.to_le_bytes());
        }
        seed
    }
}

impl SeedableRng for ChaCha8 {
    type Seed = [u8; 32];

    fn from_seed(seed: [u8; 32]) -> Self {
        let mut key = [0u32; 8];
        for (k, chunk) in key.iter_mut().zip(seed.chunks_exact(4)) {
            *k = u32::from_le_bytes([chunk[0], chunk[1], chunk[2], chunk[3]]);
        }
        ChaCha8 {
            key,
            counter: 0,
            stream: 0,
            buf: [0; BLOCK_WORDS],
            index: BLOCK_WORDS as u8,
        }
    }
}

impl TryRng for ChaCha8 {
    type Error = Infallible;

    #[inline]
    fn try_next_u32(&mut self) -> Result<u32, Infallible> {
        Ok(self.next_word())
    }

    #[inline]
    fn try_next_u64(&mut self) -> Result<u64, Infallible> {
        let lo = self.next_word();
        let hi = self.next_word();
        Ok((u64::from(hi) << 32) | u64::from(lo))
    }

    fn try_fill_bytes(&mut self, dest: &mut [u8]) -> Result<(), Infallible> {
        // Words in order, little-endian; a partial last word is consumed whole (as rand's
        // block RNGs do).
        for chunk in dest.chunks_mut(4) {
            let w = self.next_word().to_le_bytes();
            chunk.copy_from_slice(&w[..chunk.len()]);
        }
        Ok(())
    }
}

/// The abstract state, `ChaCha8Rng`'s serde form: equal states give equal streams.
#[derive(Debug, PartialEq, Eq, Serialize, Deserialize)]
struct Abstract {
    seed: [u8; 32],
    stream: u64,
    word_pos: u128,
}

impl From<&ChaCha8> for Abstract {
    fn from(r: &ChaCha8) -> Self {
        Abstract {
            seed: r.get_seed(),
            stream: r.get_stream(),
            word_pos: r.get_word_pos(),
        }
    }
}

impl From<&Abstract> for ChaCha8 {
    fn from(a: &Abstract) -> Self {
        let mut r = ChaCha8::from_seed(a.seed);
        r.set_stream(a.stream);
        r.set_word_pos(a.word_pos);
        r
    }
}

impl PartialEq for ChaCha8 {
    fn eq(&self, other: &Self) -> bool {
        Abstract::from(self) == Abstract::from(other)
    }
}

impl Eq for ChaCha8 {}

impl core::fmt::Debug for ChaCha8 {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("ChaCha8 {}")
    }
}

impl Serialize for ChaCha8 {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        Abstract::from(self).serialize(s)
    }
}

impl<'de> Deserialize<'de> for ChaCha8 {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        Abstract::deserialize(d).map(|a| ChaCha8::from(&a))
    }
}

/// The ChaCha8 stream `stream` of `seed_from_u64(seed)`, created on its first draw: until then
/// 24 bytes instead of a generator (most envs never draw measurement noise). Stored (serde) as
/// the [`ChaCha8`] it stands for, so the stored form is that of an eager generator.
#[derive(Clone)]
pub struct LazyStream {
    seed: u64,
    stream: u64,
    rng: Option<Box<ChaCha8>>,
}

impl LazyStream {
    /// The stream, not yet created.
    pub fn new(seed: u64, stream: u64) -> Self {
        LazyStream {
            seed,
            stream,
            rng: None,
        }
    }

    fn fresh(seed: u64, stream: u64) -> ChaCha8 {
        let mut r = ChaCha8::seed_from_u64(seed);
        r.set_stream(stream);
        r
    }

    /// The generator (created now if it was not).
    #[inline]
    pub fn get(&mut self) -> &mut ChaCha8 {
        let (seed, stream) = (self.seed, self.stream);
        self.rng
            .get_or_insert_with(|| Box::new(Self::fresh(seed, stream)))
    }

    /// The stream position in words (0 until the first draw).
    pub fn get_word_pos(&self) -> u128 {
        self.rng.as_ref().map_or(0, |r| r.get_word_pos())
    }

    fn current(&self) -> ChaCha8 {
        self.rng
            .as_deref()
            .cloned()
            .unwrap_or_else(|| Self::fresh(self.seed, self.stream))
    }
}

impl PartialEq for LazyStream {
    fn eq(&self, other: &Self) -> bool {
        self.current() == other.current()
    }
}

impl core::fmt::Debug for LazyStream {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("LazyStream {}")
    }
}

impl Serialize for LazyStream {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.current().serialize(s)
    }
}

impl<'de> Deserialize<'de> for LazyStream {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let rng = ChaCha8::deserialize(d)?;
        Ok(LazyStream {
            seed: 0, // not recoverable from the stored generator, and not needed: it exists
            stream: rng.get_stream(),
            rng: Some(Box::new(rng)),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, RngExt};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn the_sse2_block_equals_the_scalar_one() {
        // Words that exercise every bit, and the counter and stream words near wrapping.
        let mut s = 0x0123_4567_89ab_cdefu64;
        for k in 0..2000 {
            let init: [u32; 16] = std::array::from_fn(|i| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                match (k % 3, i) {
                    (1, 12..=15) => u32::MAX - (s as u32 & 3),
                    _ => (s >> 16) as u32,
                }
            });
            assert_eq!(block(&init), block_scalar(&init), "state {init:?}");
        }
    }

    /// A small deterministic op generator (no RNG under test involved).
    fn ops(seed: u64, n: usize) -> Vec<u8> {
        let mut s = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                (s % 7) as u8
            })
            .collect()
    }

    #[test]
    fn same_stream_as_rand_chacha_under_every_operation() {
        for seed in [0u64, 1, 42, u64::MAX] {
            let mut a = ChaCha8Rng::seed_from_u64(seed);
            let mut b = ChaCha8::seed_from_u64(seed);
            assert_eq!(a.get_seed(), b.get_seed());
            for (k, op) in ops(seed, 4000).into_iter().enumerate() {
                match op {
                    0 | 1 => assert_eq!(a.next_u32(), b.next_u32(), "seed {seed} op {k}"),
                    2 | 3 => assert_eq!(a.next_u64(), b.next_u64(), "seed {seed} op {k}"),
                    4 => assert_eq!(a.random::<f64>(), b.random::<f64>(), "seed {seed} op {k}"),
                    5 => {
                        let (mut x, mut y) = ([0u8; 7], [0u8; 7]);
                        a.fill_bytes(&mut x);
                        b.fill_bytes(&mut y);
                        assert_eq!(x, y, "seed {seed} op {k}");
                    }
                    _ => {
                        let pos = a.get_word_pos() + (k as u128 % 37);
                        a.set_word_pos(pos);
                        b.set_word_pos(pos);
                    }
                }
                assert_eq!(a.get_word_pos(), b.get_word_pos(), "seed {seed} op {k}");
            }
        }
    }

    #[test]
    fn streams_word_positions_and_serde_match_rand_chacha() {
        let mut a = ChaCha8Rng::seed_from_u64(7);
        let mut b = ChaCha8::seed_from_u64(7);
        for _ in 0..5 {
            a.next_u32();
            b.next_u32();
        }
        a.set_stream(1);
        b.set_stream(1);
        for _ in 0..100 {
            assert_eq!(a.next_u64(), b.next_u64());
        }
        // Positions near the ends of the counter, and the stored form (postcard bytes).
        for pos in [0u128, 15, 16, 17, (1 << 67) - 3, (1 << 68) - 1, (1u128 << 68) + 5] {
            a.set_word_pos(pos);
            b.set_word_pos(pos);
            assert_eq!(a.get_word_pos(), b.get_word_pos(), "pos {pos}");
            assert_eq!(postcard::to_stdvec(&a).unwrap(), postcard::to_stdvec(&b).unwrap());
            assert_eq!(a.next_u64(), b.next_u64(), "pos {pos}");
            let back: ChaCha8 = postcard::from_bytes(&postcard::to_stdvec(&a).unwrap()).unwrap();
            assert_eq!(back, b);
        }
        assert!(std::mem::size_of::<ChaCha8>() <= 120);
    }

    #[test]
    fn lazy_stream_is_the_eager_generator() {
        let eager = |seed| {
            let mut r = ChaCha8Rng::seed_from_u64(seed);
            r.set_stream(1);
            r
        };
        let mut lazy = LazyStream::new(9, 1);
        assert_eq!(lazy.get_word_pos(), 0);
        // Stored before and after the first draw: the eager generator's bytes.
        assert_eq!(
            postcard::to_stdvec(&lazy).unwrap(),
            postcard::to_stdvec(&eager(9)).unwrap()
        );
        let mut e = eager(9);
        for _ in 0..40 {
            assert_eq!(lazy.get().next_u64(), e.next_u64());
        }
        assert_eq!(lazy.get_word_pos(), e.get_word_pos());
        let bytes = postcard::to_stdvec(&lazy).unwrap();
        assert_eq!(bytes, postcard::to_stdvec(&e).unwrap());
        let mut back: LazyStream = postcard::from_bytes(&bytes).unwrap();
        assert!(back == lazy);
        assert_eq!(back.get().next_u32(), e.next_u32());
        assert!(std::mem::size_of::<LazyStream>() <= 24);
    }
}
