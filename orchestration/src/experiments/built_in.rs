//! The graph files compiled into `breadcrumb` (`orchestration/graphs/`), which `localize`,
//! `demo` and `bench` run when given no `--graph`.

/// The graph files compiled in, by name: `localize.toml` (`breadcrumb localize`'s and `bench`'s)
/// and `build.toml` (`breadcrumb demo`'s), which extends it.
pub(crate) const GRAPHS: &[(&str, &str)] = &[
    ("localize.toml", include_str!("../../graphs/localize.toml")),
    ("build.toml", include_str!("../../graphs/build.toml")),
    ("replay.toml", include_str!("../../graphs/replay.toml")),
];
