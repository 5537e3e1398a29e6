//! The one table between vcp's kinds of refusal and gRPC status codes: servers answer with
//! [`ErrorKind::status`] (or [`WireError::into_status`] for a typed error), clients read
//! [`ErrorKind::of`] to decide what to do. No other code picks a `tonic::Code`.

use tonic::{Code, Status};

/// What kind of refusal or failure a call met.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ErrorKind {
    /// A field of the request is missing, malformed or beyond its bound: the request can never
    /// succeed as it is.
    InvalidRequest,
    /// The other node speaks another protocol version.
    OtherVersion,
    /// The bearer token is missing or wrong.
    BadToken,
    /// The caller is known but refused: a wrong session secret, or a worker contradicted by
    /// verification.
    Forbidden,
    /// What the request names is not known here: a job, an artefact, a blob, a piece, or the
    /// calling worker itself (which then registers again).
    NotFound,
    /// The caller does not hold the task's lease (it expired, or the task went to another
    /// worker): its result is not taken.
    NotLeaseHolder,
    /// Beyond a limit of the protocol: a message larger than [`crate::MAX_MESSAGE_BYTES`], too
    /// many pieces in an announcement, a piece index past a blob's end.
    OutOfRange,
    /// The node cannot answer now (it is stopping, or cannot be reached): a later try may.
    Unavailable,
    /// The node does not serve this call: it is not a vcp node, or a release without it.
    Unsupported,
    /// The connection was cut under the call before any answer.
    CutOff,
    /// Stored bytes could not be read back.
    DataLoss,
    /// The node failed on its own account (one of its threads died).
    Internal,
}

impl ErrorKind {
    /// Every kind.
    pub const ALL: [ErrorKind; 12] = [
        ErrorKind::InvalidRequest,
        ErrorKind::OtherVersion,
        ErrorKind::BadToken,
        ErrorKind::Forbidden,
        ErrorKind::NotFound,
        ErrorKind::NotLeaseHolder,
        ErrorKind::OutOfRange,
        ErrorKind::Unavailable,
        ErrorKind::Unsupported,
        ErrorKind::CutOff,
        ErrorKind::DataLoss,
        ErrorKind::Internal,
    ];

    /// The gRPC code a call refused for this reason carries.
    pub const fn code(self) -> Code {
        match self {
            ErrorKind::InvalidRequest => Code::InvalidArgument,
            ErrorKind::OtherVersion => Code::FailedPrecondition,
            ErrorKind::BadToken => Code::Unauthenticated,
            ErrorKind::Forbidden => Code::PermissionDenied,
            ErrorKind::NotFound => Code::NotFound,
            ErrorKind::NotLeaseHolder => Code::Aborted,
            ErrorKind::OutOfRange => Code::OutOfRange,
            ErrorKind::Unavailable => Code::Unavailable,
            ErrorKind::Unsupported => Code::Unimplemented,
            ErrorKind::CutOff => Code::Cancelled,
            ErrorKind::DataLoss => Code::DataLoss,
            ErrorKind::Internal => Code::Internal,
        }
    }

    /// The kind a call's `code` means ([`ErrorKind::code`] read back); none for a code no vcp
    /// node sends and the transport does not use.
    pub const fn from_code(code: Code) -> Option<ErrorKind> {
        Some(match code {
            Code::InvalidArgument => ErrorKind::InvalidRequest,
            Code::FailedPrecondition => ErrorKind::OtherVersion,
            Code::Unauthenticated => ErrorKind::BadToken,
            Code::PermissionDenied => ErrorKind::Forbidden,
            Code::NotFound => ErrorKind::NotFound,
            Code::Aborted => ErrorKind::NotLeaseHolder,
            Code::OutOfRange => ErrorKind::OutOfRange,
            Code::Unavailable => ErrorKind::Unavailable,
            Code::Unimplemented => ErrorKind::Unsupported,
            // tonic reports a connection broken mid-call as UNKNOWN, h2's reset as CANCELLED.
            Code::Cancelled | Code::Unknown => ErrorKind::CutOff,
            Code::DataLoss => ErrorKind::DataLoss,
            Code::Internal => ErrorKind::Internal,
            Code::Ok | Code::DeadlineExceeded | Code::AlreadyExists | Code::ResourceExhausted => {
                return None;
            }
        })
    }

    /// A status of this kind saying `message`.
    pub fn status(self, message: impl Into<String>) -> Status {
        Status::new(self.code(), message)
    }

    /// The kind of a failed call.
    pub fn of(status: &Status) -> Option<ErrorKind> {
        Self::from_code(status.code())
    }
}

/// A typed error a vcp service answers with: its kind picks the code, its text is the message.
pub trait WireError: std::fmt::Display {
    /// Which kind of refusal it is.
    fn kind(&self) -> ErrorKind;

    /// The status a call refused with this error gets.
    fn into_status(self) -> Status
    where
        Self: Sized,
    {
        self.kind().status(self.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_survives_the_trip_through_a_status() {
        for kind in ErrorKind::ALL {
            let status = kind.status("why");
            assert_eq!(ErrorKind::of(&status), Some(kind), "{kind:?} as {status:?}");
            assert_eq!(status.message(), "why");
        }
    }

    #[test]
    fn no_two_kinds_share_a_code_and_every_kind_read_back_is_listed() {
        let codes: std::collections::HashSet<Code> =
            ErrorKind::ALL.iter().map(|k| k.code()).collect();
        assert_eq!(codes.len(), ErrorKind::ALL.len());
        for number in 0..=16 {
            let code = Code::from_i32(number);
            if let Some(kind) = ErrorKind::from_code(code) {
                assert!(
                    ErrorKind::ALL.contains(&kind),
                    "{code:?} reads as unlisted {kind:?}"
                );
            }
        }
        // What clients rely on: a broken connection reads as cut off, not as a refusal.
        assert_eq!(ErrorKind::from_code(Code::Unknown), Some(ErrorKind::CutOff));
        assert_eq!(ErrorKind::from_code(Code::Ok), None);
    }

    #[test]
    fn a_typed_error_answers_with_its_kind_and_its_text() {
        struct Gone;
        impl std::fmt::Display for Gone {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("job x is gone")
            }
        }
        impl WireError for Gone {
            fn kind(&self) -> ErrorKind {
                ErrorKind::NotFound
            }
        }
        let status = Gone.into_status();
        assert_eq!(status.code(), Code::NotFound);
        assert_eq!(status.message(), "job x is gone");
    }
}
