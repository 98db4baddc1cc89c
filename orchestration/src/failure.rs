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
    /// A report printed as a success would be, then a one-line error: exit status 1 (`check`
    /// of a plan with an infeasible step).
    Report {
        /// What is printed on stdout.
        value: serde_json::Value,
        /// The error line.
        why: String,
    },
}

impl Failure {
    /// A bad value of `arg`.
    pub(crate) fn bad(arg: &str, why: impl std::fmt::Display) -> Self {
        Failure::Usage(format!("invalid value for '{arg}': {why}"))
    }
}
