//! Every `vcp` command the README shows, checked against the real command line: each line of
//! its `sh` blocks that calls `vcp` (or `cargo run -- ...`) must parse with vcp's clap
//! definition, every `examples/...` path it names must exist, and the quick, self-contained
//! ones (`vcp tasks`, `vcp keys`, `vcp render`, ...) are run. The `$ vcp keys` excerpts of
//! `text` blocks must be lines of what `vcp keys` prints. The tour's commands run end to end
//! in `readme_tour.rs`.

use clap::Parser;
use std::path::Path;
use std::process::Command;
use vcp_coordinator::cli::Cli;

const README: &str = include_str!("../../README.md");

/// The code blocks of a Markdown text: (language, first line number, lines).
fn code_blocks(text: &str) -> Vec<(String, usize, Vec<&str>)> {
    let mut blocks = Vec::new();
    let mut open: Option<(String, usize, Vec<&str>)> = None;
    for (index, line) in text.lines().enumerate() {
        match (line.strip_prefix("```"), open.take()) {
            (Some(_), Some(block)) => blocks.push(block),
            (Some(language), None) => open = Some((language.trim().to_owned(), index + 2, vec![])),
            (None, Some(mut block)) => {
                block.2.push(line);
                open = Some(block);
            }
            (None, None) => {}
        }
    }
    blocks
}

/// A word of a shell line, or an operator between commands.
#[derive(Debug, PartialEq)]
enum Token {
    Word(String),
    /// `&&`, `||`, `|`, `;`: the next word starts a new command.
    Separator,
    /// `>`, `>>`, `<`, `2>`: the next word is a file, not an argument.
    Redirect,
}

/// Splits a shell line as `sh` would for our purposes: quotes, `\` escapes, comments,
/// operators. `$(...)` and `$NAME` become a placeholder value (the README's are a host name
/// and a loop's seed).
fn tokens(line: &str) -> Result<Vec<Token>, String> {
    let mut out = Vec::new();
    let mut word = String::new();
    let mut in_word = false;
    let mut chars = line.chars().peekable();
    let end_word = |word: &mut String, in_word: &mut bool, out: &mut Vec<Token>| {
        if *in_word {
            out.push(Token::Word(std::mem::take(word)));
            *in_word = false;
        }
    };
    while let Some(c) = chars.next() {
        match c {
            '#' if !in_word => break,
            ' ' | '\t' => end_word(&mut word, &mut in_word, &mut out),
            '\'' => {
                in_word = true;
                loop {
                    match chars.next() {
                        Some('\'') => break,
                        Some(c) => word.push(c),
                        None => return Err("an unclosed ' quote".into()),
                    }
                }
            }
            '"' => {
                in_word = true;
                loop {
                    match chars.next() {
                        Some('"') => break,
                        Some('\\') => word.extend(chars.next()),
                        Some(c) => word.push(c),
                        None => return Err("an unclosed \" quote".into()),
                    }
                }
            }
            '\\' => {
                in_word = true;
                word.extend(chars.next());
            }
            '$' => {
                in_word = true;
                if chars.peek() == Some(&'(') {
                    let mut depth = 0;
                    for c in chars.by_ref() {
                        match c {
                            '(' => depth += 1,
                            ')' if depth == 1 => break,
                            ')' => depth -= 1,
                            _ => {}
                        }
                    }
                    word.push_str("host");
                } else {
                    while chars
                        .peek()
                        .is_some_and(|c| c.is_ascii_alphanumeric() || *c == '_')
                    {
                        chars.next();
                    }
                    word.push('1');
                }
            }
            '&' | '|' | ';' => {
                end_word(&mut word, &mut in_word, &mut out);
                if matches!(chars.peek(), Some('&') | Some('|')) {
                    chars.next();
                }
                out.push(Token::Separator);
            }
            '>' | '<' => {
                // `2>`: the digit was a file descriptor, not a word.
                if word == "2" {
                    word.clear();
                    in_word = false;
                }
                end_word(&mut word, &mut in_word, &mut out);
                if chars.peek() == Some(&'>') {
                    chars.next();
                }
                out.push(Token::Redirect);
            }
            c => {
                in_word = true;
                word.push(c);
            }
        }
    }
    end_word(&mut word, &mut in_word, &mut out);
    Ok(out)
}

/// One `vcp` command of the README: where it is, its text, and its arguments after `vcp`.
struct ReadmeCommand {
    line: usize,
    text: String,
    args: Vec<String>,
}

/// Every `vcp` command of the README's `sh` blocks, continuation lines joined.
fn readme_commands() -> Vec<ReadmeCommand> {
    let mut commands = Vec::new();
    for (language, first, lines) in code_blocks(README) {
        if language != "sh" {
            continue;
        }
        let mut logical = String::new();
        let mut start = first;
        for (offset, line) in lines.iter().enumerate() {
            if logical.is_empty() {
                start = first + offset;
            }
            if let Some(head) = line.strip_suffix('\\') {
                logical.push_str(head);
                logical.push(' ');
                continue;
            }
            logical.push_str(line);
            let text = std::mem::take(&mut logical);
            let tokens =
                tokens(&text).unwrap_or_else(|e| panic!("README line {start}: {e}: {text}"));
            for command in tokens.split(|t| *t == Token::Separator) {
                let mut words = Vec::new();
                let mut redirected = false;
                for token in command {
                    match token {
                        Token::Redirect => redirected = true,
                        Token::Word(_) if redirected => redirected = false,
                        Token::Word(word) => words.push(word.clone()),
                        Token::Separator => unreachable!(),
                    }
                }
                // `cargo run --release -- ARGS` is `vcp ARGS`.
                let args = match words.first().map(String::as_str) {
                    Some("vcp") => words[1..].to_vec(),
                    Some("cargo") if words.get(1).map(String::as_str) == Some("run") => {
                        match words.iter().position(|w| w == "--") {
                            Some(dash) => words[dash + 1..].to_vec(),
                            None => continue,
                        }
                    }
                    _ => continue,
                };
                commands.push(ReadmeCommand {
                    line: start,
                    text: text.trim().to_owned(),
                    args,
                });
            }
        }
    }
    commands
}

fn repo() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

#[test]
fn the_shell_splitter_reads_the_readme_s_forms() {
    let words = |line: &str| -> Vec<Token> { tokens(line).unwrap() };
    let w = |s: &str| Token::Word(s.into());
    assert_eq!(
        words("vcp man --out ~/m && man vcp-run   # comment"),
        [
            w("vcp"),
            w("man"),
            w("--out"),
            w("~/m"),
            Token::Separator,
            w("man"),
            w("vcp-run")
        ]
    );
    assert_eq!(
        words("vcp completions bash > ~/x/vcp"),
        [
            w("vcp"),
            w("completions"),
            w("bash"),
            Token::Redirect,
            w("~/x/vcp")
        ]
    );
    assert_eq!(
        words("vcp worker --advertise http://$(hostname):7879 --seed $seed 'a b' \"c\\\"d\""),
        [
            w("vcp"),
            w("worker"),
            w("--advertise"),
            w("http://host:7879"),
            w("--seed"),
            w("1"),
            w("a b"),
            w("c\"d")
        ]
    );
    assert!(tokens("vcp run 'open").is_err());
}

#[test]
fn every_readme_command_parses_and_names_existing_examples() {
    let commands = readme_commands();
    // Enough to know the extraction found the README's commands, not a few of them.
    assert!(
        commands.len() >= 25,
        "only {} vcp commands found in the README",
        commands.len()
    );
    let mut failures = Vec::new();
    for command in &commands {
        let argv = std::iter::once("vcp".to_owned()).chain(command.args.iter().cloned());
        if let Err(error) = Cli::try_parse_from(argv) {
            failures.push(format!(
                "README line {}: `{}` does not parse:\n{}",
                command.line,
                command.text,
                error.render()
            ));
        }
        for path in command.args.iter().filter(|a| a.starts_with("examples/")) {
            if !repo().join(path).exists() {
                failures.push(format!(
                    "README line {}: `{}` names {path}, which does not exist",
                    command.line, command.text
                ));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}

/// Commands that are quick and need nothing but the repository: run for real.
const RUN_FOR_REAL: &[&str] = &["tasks", "keys", "render", "completions", "man"];

#[test]
fn the_quick_readme_commands_run() {
    let dir = tempfile::tempdir().unwrap();
    let mut ran = Vec::new();
    for (index, command) in readme_commands().iter().enumerate() {
        let Some(verb) = command.args.first() else {
            continue;
        };
        if !RUN_FOR_REAL.contains(&verb.as_str()) {
            continue;
        }
        // Outputs go to a fresh directory of the test's (`-o /tmp/x` and `-o render/small`
        // alike), so that two commands writing the same place do not collide.
        let mut args = command.args.clone();
        for i in 1..args.len() {
            if matches!(args[i - 1].as_str(), "-o" | "--out") {
                args[i] = dir
                    .path()
                    .join(format!("out-{index}"))
                    .display()
                    .to_string();
            }
        }
        let output = Command::new(env!("CARGO_BIN_EXE_vcp"))
            .args(&args)
            .current_dir(repo())
            .env("NO_COLOR", "1")
            .output()
            .unwrap();
        assert!(
            output.status.success(),
            "README line {}: `{}` failed ({}):\n{}",
            command.line,
            command.text,
            output.status,
            String::from_utf8_lossy(&output.stderr)
        );
        ran.push(verb.clone());
    }
    for verb in ["render", "completions", "man"] {
        assert!(
            ran.iter().any(|v| v == verb),
            "no `vcp {verb}` ran: {ran:?}"
        );
    }
}

#[test]
fn the_readme_s_vcp_keys_excerpts_are_what_vcp_keys_prints() {
    let mut excerpts = 0;
    for (language, first, lines) in code_blocks(README) {
        let Some(command) = lines.first().and_then(|l| l.strip_prefix("$ vcp keys")) else {
            continue;
        };
        assert_eq!(language, "text", "README line {first}");
        let args: Vec<&str> = std::iter::once("keys")
            .chain(command.split_whitespace())
            .collect();
        let output = Command::new(env!("CARGO_BIN_EXE_vcp"))
            .args(&args)
            .output()
            .unwrap();
        assert!(output.status.success(), "vcp {args:?} failed");
        let printed = String::from_utf8(output.stdout).unwrap();
        let mut printed_lines = printed.lines();
        // The excerpt's lines, in the order `vcp keys` prints them ("..." marks a cut).
        for (offset, line) in lines[1..].iter().enumerate() {
            if line.trim() == "..." {
                continue;
            }
            assert!(
                printed_lines.any(|p| p == *line),
                "README line {}: `{line}` is not what `vcp {}` prints (in this order):\n{printed}",
                first + 1 + offset,
                args.join(" ")
            );
        }
        excerpts += 1;
    }
    assert!(excerpts >= 2, "the README shows the rlvc and vapi keys");
}
