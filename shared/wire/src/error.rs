//! The errors of the wire crate, one enum per kind of operation.

/// A run id, link id or service name that does not follow the scheme of [`crate::names`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum NameError {
    /// The id is empty or longer than allowed.
    #[error("{what} has {len} bytes; it must have 1 to {max}")]
    BadLength {
        /// Which id ("run id", "link id").
        what: &'static str,
        /// Its length in bytes.
        len: usize,
        /// The largest allowed length in bytes.
        max: usize,
    },
    /// The id holds a character outside `[A-Za-z0-9_-]`, or does not start with a letter or
    /// digit.
    #[error("{what} has {found:?} at byte {at}; allowed are ASCII letters, digits, '-' and '_', starting with a letter or digit")]
    BadCharacter {
        /// Which id.
        what: &'static str,
        /// The byte offset of the offending character.
        at: usize,
        /// The offending character.
        found: char,
    },
    /// A label read from shared memory is not UTF-8.
    #[error("label is not valid UTF-8")]
    NotUtf8,
    /// iceoryx2 refused the assembled service name.
    #[error("iceoryx2 rejects service name {name:?}: {reason}")]
    Rejected {
        /// The name that was built.
        name: String,
        /// iceoryx2's error, as text.
        reason: String,
    },
}

/// An integer code or a name that is not one of an enum's documented values.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum CodeError {
    /// The integer code is not defined.
    #[error("unknown {what} code {code}")]
    UnknownCode {
        /// Which enum ("party", "sync status", ...).
        what: &'static str,
        /// The code found.
        code: u8,
    },
    /// The name is not defined.
    #[error("unknown {what} name {name:?}")]
    UnknownName {
        /// Which enum.
        what: &'static str,
        /// The name found.
        name: String,
    },
}

/// Opening or creating an iceoryx2 node, service or port failed. iceoryx2 has one error enum
/// per operation; they are kept here as text, with the operation and the service name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum PortError {
    /// The service name is invalid.
    #[error(transparent)]
    Name(#[from] NameError),
    /// An iceoryx2 call failed.
    #[error("{op} for {name:?} failed: {reason}")]
    Iceoryx {
        /// The operation ("create node", "open or create publish-subscribe service", ...).
        op: &'static str,
        /// The node or service name concerned.
        name: String,
        /// iceoryx2's error, as text (`Debug` of its error enum).
        reason: String,
    },
}

impl PortError {
    pub(crate) fn iceoryx(op: &'static str, name: &str, e: impl core::fmt::Debug) -> PortError {
        PortError::Iceoryx {
            op,
            name: name.to_owned(),
            reason: format!("{e:?}"),
        }
    }
}
