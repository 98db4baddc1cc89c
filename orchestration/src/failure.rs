//! How a subcommand fails: the exit status and the lines it prints.

/// A failure, reported as one line.
#[derive(Debug)]
pub(crate) enum Failure {
    /// Bad input: exit status 2.
    Usage(String),
    /// The work failed: exit status 1.
    Run(String),
    /// A graph's problems (`graph check`): exit status 1, one line each on stdout.
    Problems(Vec<String>),
}

impl Failure {
    /// A bad value of `arg`.
    pub(crate) fn bad(arg: &str, why: impl std::fmt::Display) -> Self {
        Failure::Usage(format!("invalid value for '{arg}': {why}"))
    }
}
