//! Value parsers for the command line: each refuses a bad value with a message clap attaches to
//! the argument's name.

/// Largest coordinate magnitude accepted, metres: far beyond any structure, and far from the
/// range where distances overflow or lose their centimetres.
pub(crate) const MAX_COORDINATE_M: f64 = 1e6;

/// Parses `X[,Y[,Z]]`: one to three finite numbers.
pub(crate) fn coords(s: &str) -> Result<Vec<f64>, String> {
    let values = numbers(s)?;
    if values.is_empty() || values.len() > 3 {
        return Err(format!(
            "expected 1 to 3 comma-separated numbers, got {s:?}"
        ));
    }
    Ok(values)
}

/// Parses `X,Y,Z`: exactly three finite numbers.
pub(crate) fn xyz(s: &str) -> Result<[f64; 3], String> {
    let v = numbers(s)?;
    <[f64; 3]>::try_from(v.as_slice())
        .map_err(|_| format!("expected 3 comma-separated numbers X,Y,Z, got {s:?}"))
}

/// A marker's world pose on the command line: `ID:X,Y,Z[:YAW]`, yaw in degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct MarkerSpec {
    pub id: u32,
    pub position: [f64; 3],
    pub yaw_deg: f64,
}

/// Parses `ID:X,Y,Z[:YAW]`.
pub(crate) fn marker_spec(s: &str) -> Result<MarkerSpec, String> {
    let parts: Vec<&str> = s.split(':').collect();
    let (id, pos, yaw) = match parts.as_slice() {
        [id, pos] => (*id, *pos, None),
        [id, pos, yaw] => (*id, *pos, Some(*yaw)),
        _ => return Err(format!("expected ID:X,Y,Z[:YAW], got {s:?}")),
    };
    let id = id
        .trim()
        .parse::<u32>()
        .map_err(|_| format!("marker id must be a non-negative integer, got {id:?}"))?;
    let position = xyz(pos)?;
    let yaw_deg = match yaw {
        Some(y) => finite(y)?,
        None => 0.0,
    };
    Ok(MarkerSpec {
        id,
        position,
        yaw_deg,
    })
}

/// A finite number.
pub(crate) fn finite(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("expected a number, got {s:?}"))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("expected a finite number, got {s:?}"))
    }
}

/// A finite number > 0.
pub(crate) fn positive(s: &str) -> Result<f64, String> {
    let v = finite(s)?;
    if v > 0.0 {
        Ok(v)
    } else {
        Err(format!("must be greater than 0, got {v}"))
    }
}

/// A certainty, strictly between 0 and 1.
pub(crate) fn certainty(s: &str) -> Result<f64, String> {
    let v = finite(s)?;
    if v > 0.0 && v < 1.0 {
        Ok(v)
    } else {
        Err(format!("must lie strictly between 0 and 1, got {v}"))
    }
}

fn numbers(s: &str) -> Result<Vec<f64>, String> {
    s.split(',')
        .map(|v| {
            let v = finite(v)?;
            if v.abs() <= MAX_COORDINATE_M {
                Ok(v)
            } else {
                Err(format!("coordinate {v} is beyond ±{MAX_COORDINATE_M} m"))
            }
        })
        .collect()
}

/// A finite number in `(0, max]`.
fn positive_at_most(s: &str, max: f64, unit: &str) -> Result<f64, String> {
    let v = positive(s)?;
    if v <= max {
        Ok(v)
    } else {
        Err(format!("must be at most {max} {unit}, got {s}"))
    }
}

/// Longest duration an argument takes, seconds: a week.
pub(crate) const MAX_DURATION_S: f64 = 604_800.0;

/// A duration in seconds, in `(0, MAX_DURATION_S]` (`inf`, NaN and 0 are refused before anything
/// starts).
pub(crate) fn duration_s(s: &str) -> Result<f64, String> {
    positive_at_most(s, MAX_DURATION_S, "s")
}

/// Most hops a walk may be allowed.
pub(crate) const MAX_HOPS: usize = 1_000_000;

/// A hop limit in `1..=MAX_HOPS`.
pub(crate) fn hops(s: &str) -> Result<usize, String> {
    match s.trim().parse::<usize>() {
        Ok(n) if (1..=MAX_HOPS).contains(&n) => Ok(n),
        Ok(n) => Err(format!("must be between 1 and {MAX_HOPS}, got {n}")),
        Err(_) => Err(format!("expected a whole number of hops, got {s:?}")),
    }
}

/// A length in metres, in `(0, 1e6]`.
pub(crate) fn length_m(s: &str) -> Result<f64, String> {
    positive_at_most(s, MAX_COORDINATE_M, "m")
}

/// A marker side or acceptance radius in metres, in `(0, 10]`.
pub(crate) fn small_length_m(s: &str) -> Result<f64, String> {
    positive_at_most(s, 10.0, "m")
}

/// A pixel noise, in `(0, 100]` pixels.
pub(crate) fn pixels(s: &str) -> Result<f64, String> {
    positive_at_most(s, 100.0, "px")
}

/// A `--namespace` value, checked as the runtime checks it.
pub(crate) fn namespace(s: &str) -> Result<breadcrumb_interfaces::Namespace, String> {
    breadcrumb_interfaces::Namespace::new(s).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parsers_accept_and_refuse() {
        assert_eq!(coords("-0.1").unwrap(), vec![-0.1]);
        assert_eq!(coords("1,2,3").unwrap(), vec![1.0, 2.0, 3.0]);
        assert!(coords("1,2,3,4").is_err());
        assert!(coords("1,,2").is_err());
        assert!(coords("nan").is_err());
        assert!(coords("inf").is_err());
        assert!(xyz("1,2").is_err());
        let m = marker_spec("7:1,2,0:90").unwrap();
        assert_eq!((m.id, m.position, m.yaw_deg), (7, [1.0, 2.0, 0.0], 90.0));
        assert_eq!(marker_spec("0:1,2,0").unwrap().yaw_deg, 0.0);
        assert!(marker_spec("x:1,2,0").is_err());
        assert!(marker_spec("-1:1,2,0").is_err());
        assert!(marker_spec("1:1,2").is_err());
        assert!(marker_spec("1:1,2,3:4:5").is_err());
        assert!(positive("0").is_err());
        assert!(coords("1e7").is_err());
        assert!(small_length_m("1e308").is_err() && small_length_m("0.1").is_ok());
        assert!(pixels("101").is_err());
        assert!(certainty("1").is_err());
        assert!(certainty("0.95").is_ok());
    }
}
