//! The seeded random stream of the fuzz cases and the mutations every target shares:
//! interesting values (boundaries, huge lengths, NaN and infinities) and byte-level
//! havoc (bit flips, overwrites, insertions, deletions, truncation).

/// splitmix64: a small, fast, well-mixed generator; each case gets its own stream from
/// (seed, case), so a case can be regenerated alone.
#[derive(Debug, Clone)]
pub struct Rng(u64);

fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

impl Rng {
    /// The stream of case `case` of a run seeded `seed`.
    pub fn for_case(seed: u64, case: u64) -> Self {
        Rng(mix(seed ^ mix(case.wrapping_add(0x9e37_79b9_7f4a_7c15))))
    }

    /// A stream from any 64-bit value.
    pub fn new(seed: u64) -> Self {
        Rng(mix(seed))
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        mix(self.0)
    }

    /// Uniform in `0..n` (0 when `n` is 0).
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next_u64() % n as u64) as usize
        }
    }

    /// Uniform in `lo..=hi`.
    pub fn range(&mut self, lo: usize, hi: usize) -> usize {
        lo + self.below(hi - lo + 1)
    }

    /// True one time in `n`.
    pub fn one_in(&mut self, n: usize) -> bool {
        self.below(n) == 0
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    pub fn pick<'a, T>(&mut self, items: &'a [T]) -> &'a T {
        &items[self.below(items.len())]
    }

    pub fn byte(&mut self) -> u8 {
        self.next_u64() as u8
    }

    pub fn bytes(&mut self, n: usize) -> Vec<u8> {
        (0..n).map(|_| self.byte()).collect()
    }
}

/// FNV-1a of some bytes: decisions a target takes from its input alone (so that a saved
/// input replays the same way).
pub fn hash(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

pub const U64S: &[u64] = &[
    0,
    1,
    7,
    0x7fff_ffff,
    0xffff_ffff,
    1 << 32,
    1 << 40,
    1 << 48,
    (1 << 62) + 1,
    i64::MAX as u64,
    1 << 63,
    u64::MAX - 8,
    u64::MAX - 1,
    u64::MAX,
];

pub const U32S: &[u32] = &[
    0,
    1,
    2,
    255,
    256,
    8191,
    8192,
    8193,
    65535,
    65536,
    1 << 24,
    1 << 30,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_fffe,
    0xffff_ffff,
];

pub const U16S: &[u16] = &[0, 1, 2, 3, 8, 255, 256, 8192, 8193, 0x7fff, 0x8000, 0xfffe, 0xffff];

pub const F64S: &[f64] = &[
    f64::NAN,
    f64::INFINITY,
    f64::NEG_INFINITY,
    0.0,
    -0.0,
    1.0,
    -1.0,
    1e-300,
    5e-324,
    f64::MIN_POSITIVE,
    1e9,
    1e18,
    1e308,
    -1e308,
    f64::MAX,
    f64::MIN,
];

/// Number-like texts for text formats (CSV cells, metadata values).
pub const NUMBER_TEXTS: &[&str] = &[
    "NaN",
    "nan",
    "-nan",
    "inf",
    "-inf",
    "+inf",
    "infinity",
    "-Infinity",
    "1e308",
    "1e309",
    "-1e309",
    "1e-300",
    "5e-324",
    "0",
    "-0",
    "-1",
    "0.0",
    "1.5",
    "18446744073709551615",
    "18446744073709551616",
    "9223372036854775808",
    "-9223372036854775809",
    "4294967295",
    "4294967296",
    "65536",
    "8193",
    "99999999999999999999999999999999",
    "1e",
    "--1",
    ".",
    "0x10",
    "1_000",
    " 12 ",
    "",
];

/// A value of `values`, or a random one, or near a random one.
pub fn interesting_u64(rng: &mut Rng) -> u64 {
    match rng.below(4) {
        0 => rng.next_u64(),
        1 => 1u64 << rng.below(64),
        _ => *rng.pick(U64S),
    }
}

pub fn interesting_u32(rng: &mut Rng) -> u32 {
    match rng.below(4) {
        0 => rng.next_u64() as u32,
        1 => 1u32 << rng.below(32),
        _ => *rng.pick(U32S),
    }
}

pub fn interesting_f64(rng: &mut Rng) -> f64 {
    match rng.below(4) {
        0 => f64::from_bits(rng.next_u64()),
        1 => (rng.unit() - 0.5) * 10f64.powi(rng.range(0, 40) as i32),
        _ => *rng.pick(F64S),
    }
}

/// A very long or odd string (cells, paths, metadata).
pub fn odd_string(rng: &mut Rng) -> String {
    match rng.below(6) {
        0 => "x".repeat(*rng.pick(&[255usize, 4097, 70000, 1 << 20])),
        1 => "é∂😀\u{202e}".repeat(rng.range(1, 500)),
        2 => "\0".into(),
        3 => "a\nb\r\nc".into(),
        4 => "\"quoted, with comma\"".into(),
        _ => {
            let n = rng.range(1, 64);
            String::from_utf8_lossy(&rng.bytes(n)).into_owned()
        }
    }
}

/// One random byte-level change: bit flip, byte or word overwrite with an interesting
/// value, insertion, deletion, duplication of a range, truncation, appended garbage.
pub fn havoc_once(rng: &mut Rng, data: &mut Vec<u8>) {
    let len = data.len();
    match rng.below(10) {
        0 | 1 if len > 0 => {
            let i = rng.below(len);
            data[i] ^= 1 << rng.below(8);
        }
        2 if len > 0 => {
            let i = rng.below(len);
            data[i] = *rng.pick(&[0u8, 1, 0x7f, 0x80, 0xff, b'0', b'9', b'\n', b',', b'"']);
        }
        3 if len >= 8 => {
            let i = rng.below(len - 7);
            let v = interesting_u64(rng);
            let b = if rng.one_in(2) {
                v.to_le_bytes()
            } else {
                v.to_be_bytes()
            };
            data[i..i + 8].copy_from_slice(&b);
        }
        4 if len >= 4 => {
            let i = rng.below(len - 3);
            let v = interesting_u32(rng);
            let b = if rng.one_in(2) {
                v.to_le_bytes()
            } else {
                v.to_be_bytes()
            };
            data[i..i + 4].copy_from_slice(&b);
        }
        5 => {
            let i = rng.below(len + 1);
            let n = rng.range(1, 32);
            let bytes = rng.bytes(n);
            data.splice(i..i, bytes);
        }
        6 if len > 0 => {
            let i = rng.below(len);
            let n = rng.range(1, (len - i).min(256));
            data.drain(i..i + n);
        }
        7 if len > 0 => {
            let i = rng.below(len);
            let n = rng.range(1, (len - i).min(4096));
            let copy = data[i..i + n].to_vec();
            let at = rng.below(len + 1);
            data.splice(at..at, copy);
        }
        8 if len > 0 => data.truncate(rng.below(len)),
        _ => {
            let n = rng.range(1, 64);
            let bytes = rng.bytes(n);
            data.extend_from_slice(&bytes);
        }
    }
}

/// 1 to `max` havoc changes.
pub fn havoc(rng: &mut Rng, data: &mut Vec<u8>, max: usize) {
    for _ in 0..rng.range(1, max) {
        havoc_once(rng, data);
    }
}

/// CRC-32 (IEEE, as PNG and MCAP use it).
pub fn crc32(parts: &[&[u8]]) -> u32 {
    let mut crc = 0xffff_ffffu32;
    for part in parts {
        for &b in *part {
            crc ^= u32::from(b);
            for _ in 0..8 {
                crc = if crc & 1 != 0 {
                    (crc >> 1) ^ 0xedb8_8320
                } else {
                    crc >> 1
                };
            }
        }
    }
    !crc
}

/// Adler-32 (zlib's checksum).
pub fn adler32(data: &[u8]) -> u32 {
    let (mut a, mut b) = (1u32, 0u32);
    for &x in data {
        a = (a + u32::from(x)) % 65521;
        b = (b + a) % 65521;
    }
    (b << 16) | a
}

/// A zlib stream of `data` in stored (uncompressed) deflate blocks: lets a PNG be built
/// with any header and any scanlines, without a compressor.
pub fn zlib_stored(data: &[u8]) -> Vec<u8> {
    let mut out = vec![0x78, 0x01];
    let mut chunks = data.chunks(65535).peekable();
    if chunks.peek().is_none() {
        out.extend_from_slice(&[1, 0, 0, 0xff, 0xff]);
    }
    while let Some(c) = chunks.next() {
        out.push(u8::from(chunks.peek().is_none()));
        let n = c.len() as u16;
        out.extend_from_slice(&n.to_le_bytes());
        out.extend_from_slice(&(!n).to_le_bytes());
        out.extend_from_slice(c);
    }
    out.extend_from_slice(&adler32(data).to_be_bytes());
    out
}
