//! What `vcp` prints for a person on stderr: `error:` and `warning:` labels, coloured only
//! where someone reads them (a terminal) and `NO_COLOR` (no-color.org) is not set. Log lines
//! (`RUST_LOG`) follow the same rule.

use std::io::IsTerminal;

/// Whether stderr gets colour: it is a terminal and `NO_COLOR` is unset or empty.
pub fn colour_on_stderr() -> bool {
    wants_colour(
        std::io::stderr().is_terminal(),
        std::env::var_os("NO_COLOR"),
    )
}

fn wants_colour(terminal: bool, no_color: Option<std::ffi::OsString>) -> bool {
    terminal && no_color.is_none_or(|value| value.is_empty())
}

/// `error:`, in bold red when `colour`.
pub fn error_label(colour: bool) -> &'static str {
    if colour {
        "\x1b[1;31merror:\x1b[0m"
    } else {
        "error:"
    }
}

/// `warning:`, in bold yellow when `colour`.
pub fn warning_label(colour: bool) -> &'static str {
    if colour {
        "\x1b[1;33mwarning:\x1b[0m"
    } else {
        "warning:"
    }
}

/// Prints `warning: message` on stderr, the label coloured as [`colour_on_stderr`] says.
pub fn warn(message: &str) {
    eprintln!("{}", warning_line(message, colour_on_stderr()));
}

/// The line [`warn`] prints. A message that already starts with `warning: ` (vcp_core's
/// perception check writes its line whole) keeps one label.
fn warning_line(message: &str, colour: bool) -> String {
    let message = message.strip_prefix("warning: ").unwrap_or(message);
    format!("{} {message}", warning_label(colour))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_are_coloured_on_a_terminal_unless_no_color_is_set() {
        assert!(wants_colour(true, None));
        // NO_COLOR set to anything but the empty string turns colour off.
        assert!(!wants_colour(true, Some("1".into())));
        assert!(wants_colour(true, Some("".into())));
        assert!(!wants_colour(false, None));
        assert_eq!(error_label(false), "error:");
        assert!(error_label(true).starts_with('\x1b') && error_label(true).contains("error:"));
        assert_eq!(warning_label(false), "warning:");
        assert!(
            warning_label(true).starts_with('\x1b') && warning_label(true).contains("warning:")
        );
    }

    #[test]
    fn a_warning_line_has_one_label() {
        assert_eq!(
            warning_line("3 of 15 views", false),
            "warning: 3 of 15 views"
        );
        assert_eq!(
            warning_line("warning: 3 of 15 views", false),
            "warning: 3 of 15 views"
        );
        let coloured = warning_line("warning: 3 of 15 views", true);
        assert_eq!(coloured.matches("warning:").count(), 1, "{coloured}");
        assert!(coloured.starts_with("\x1b[1;33m"));
    }
}
