//! A value of a job file out of its range: the one error every `validate()` of the library
//! returns, naming the key and what would have been accepted.

/// A key whose value cannot be used. Validators of a table (`[rlvc]`, `[task.gridworld]`)
/// name their own keys; [`ParamError::within`] adds the table's name on the way out, so the
/// key a user reads is the dotted path of the job file (`rlvc.discount`).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{key}` is invalid: expected {expected}")]
pub struct ParamError {
    /// The dotted key, relative to the table that checked it.
    pub key: String,
    /// What the key may be (and, where it helps, what it was).
    pub expected: String,
}

impl ParamError {
    /// `key` is invalid: it should have been `expected`.
    pub fn new(key: impl Into<String>, expected: impl Into<String>) -> ParamError {
        ParamError {
            key: key.into(),
            expected: expected.into(),
        }
    }

    /// The same error, its key read from the table `section` above: `discount` within `rlvc`
    /// is `rlvc.discount`.
    pub fn within(self, section: &str) -> ParamError {
        ParamError {
            key: format!("{section}.{}", self.key),
            expected: self.expected,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_message_names_the_full_key_and_what_was_expected() {
        let error = ParamError::new("discount", "a number in [0, 1)").within("vapi");
        assert_eq!(error.key, "vapi.discount");
        assert_eq!(
            error.to_string(),
            "`vapi.discount` is invalid: expected a number in [0, 1)"
        );
        let nested = ParamError::new("max_keypoints", "at least 1")
            .within("features")
            .within("rlvc");
        assert_eq!(nested.key, "rlvc.features.max_keypoints");
    }
}
