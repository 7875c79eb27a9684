//! The stored state format of the Python objects: what `EnvCore.to_bytes`,
//! `BatchCore.to_bytes` and `ControllerCore.to_bytes` write, and what their
//! pickles (and so those of the envs, vector envs and controllers that hold
//! them) carry.
//!
//! A state is an 8-byte tag, then the postcard encoding of the core object:
//!
//! | bytes | content |
//! |---|---|
//! | 0–4 | `OASMC` |
//! | 5 | what it is: `E` an env, `B` a batch (vector env), `C` a controller |
//! | 6 | the format version ([`STATE_VERSION`]) |
//! | 7 | `0xA5` |
//!
//! Bumping [`STATE_VERSION`] is due whenever the postcard layout of `Env`,
//! `BatchEnv` or `Controller` changes (a new field, a reordered one, a new
//! enum variant in the middle); a state of another version is then refused
//! with a `ValueError` naming its version and the supported one, instead of
//! decoding into something else.
//!
//! Version 2 changed only the controller's layout (a learned policy's network
//! gained its `odd` flag), so envs and batches of version 1 are still read and
//! controllers of version 1 are refused ([`Kind::oldest`]).
//!
//! States written before the tag existed (plain postcard) are version 1, and
//! envs and batches among them are still read: they cannot start with the tag. A batch's or controller's
//! encoding starts with an enum variant index (0 or 1, never `O`), an env's
//! with the nominal plant's first parameter (`g >= 0` as 8 little-endian
//! bytes), and the tag read as such an `f64` is negative (its last byte,
//! `0xA5`, has the sign bit set), which no valid state has.

use crate::error::{Error, Result};

/// The version of the stored state format this build writes and reads.
pub(crate) const STATE_VERSION: u8 = 2;

const MAGIC: &[u8; 5] = b"OASMC";
const MARK: u8 = 0xA5;
const TAG_LEN: usize = 8;

/// What a stored state holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Kind {
    Env,
    Batch,
    Controller,
}

impl Kind {
    fn byte(self) -> u8 {
        match self {
            Kind::Env => b'E',
            Kind::Batch => b'B',
            Kind::Controller => b'C',
        }
    }

    fn from_byte(b: u8) -> Option<Self> {
        [Kind::Env, Kind::Batch, Kind::Controller]
            .into_iter()
            .find(|k| k.byte() == b)
    }

    /// The oldest version of this kind this build reads: the last one whose layout
    /// of it is the current one.
    fn oldest(self) -> u8 {
        match self {
            Kind::Env | Kind::Batch => 1,
            Kind::Controller => 2,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Kind::Env => "an env (EnvCore)",
            Kind::Batch => "a vector env (BatchCore)",
            Kind::Controller => "a controller (ControllerCore)",
        }
    }
}

/// The error for a state of `kind` written in a `version` this build does not read.
fn unsupported(kind: Kind, version: u8) -> Error {
    let lo = kind.oldest();
    let reads = if lo == STATE_VERSION {
        format!("version {lo}")
    } else {
        format!("versions {lo} to {STATE_VERSION}")
    };
    let newer = if version > STATE_VERSION {
        " (it was written by a newer oasmc-gym)"
    } else {
        ""
    };
    Error::State(format!(
        "state format version {version} is not supported{newer}: oasmc-gym {} reads {reads} of {}",
        env!("CARGO_PKG_VERSION"),
        kind.name()
    ))
}

/// `payload` (a postcard encoding of `kind`) with the tag of the current version.
pub(crate) fn tagged(kind: Kind, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(TAG_LEN + payload.len());
    out.extend_from_slice(MAGIC);
    out.extend([kind.byte(), STATE_VERSION, MARK]);
    out.extend_from_slice(payload);
    out
}

/// The postcard payload of a stored state of `kind`: after the tag, or the
/// whole of `data` for an untagged (version 1) state. A tag of another
/// version, of another kind or a damaged tag is an [`Error::State`].
pub(crate) fn payload(kind: Kind, data: &[u8]) -> Result<&[u8]> {
    if !data.starts_with(MAGIC) {
        // Untagged: version 1 (see the module's notes).
        return if kind.oldest() <= 1 {
            Ok(data)
        } else {
            Err(unsupported(kind, 1))
        };
    }
    let Some(&[k, version, mark]) = data.get(MAGIC.len()..TAG_LEN) else {
        return Err(Error::State("the state's tag is cut short".into()));
    };
    let Some(found) = Kind::from_byte(k).filter(|_| mark == MARK) else {
        return Err(Error::State(
            "the state's tag is damaged (not a state written by oasmc-gym)".into(),
        ));
    };
    if !(found.oldest()..=STATE_VERSION).contains(&version) {
        return Err(unsupported(found, version));
    }
    if found != kind {
        return Err(Error::State(format!(
            "the state is {}, not {}",
            found.name(),
            kind.name()
        )));
    }
    Ok(&data[TAG_LEN..])
}
