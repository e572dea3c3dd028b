//! What a parameter may be: each [`Rule`] both checks a value and says in
//! words what it allows, so the out-of-range error and `docs/CONFIG.md` print
//! the text the check enforces; and the reference row of a parameter.

use super::ConfigError;
use serde::Serialize;

/// One parameter as the reference documents it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ParamDoc {
    /// Dotted key, e.g. `ppo.envs`.
    pub key: &'static str,
    /// Unit, `-` where there is none.
    pub unit: &'static str,
    /// The default, as TOML.
    pub default: String,
    /// What is allowed.
    pub valid: String,
    /// What it means and where the value comes from (paper, SB3, assumption).
    pub doc: String,
}

/// Checks one value; the error names the key.
pub(super) fn check(
    ok: bool,
    key: &'static str,
    value: impl std::fmt::Debug,
    expected: impl Into<String>,
) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(ConfigError::OutOfRange {
            key,
            value: format!("{value:?}"),
            expected: expected.into(),
        })
    }
}

pub(super) fn positive(x: f64) -> bool {
    x.is_finite() && x > 0.0
}

pub(super) fn non_negative(x: f64) -> bool {
    x.is_finite() && x >= 0.0
}

/// What a parameter may be. Each rule is one value that both checks a value
/// and says in words what it allows: the out-of-range error and
/// `docs/CONFIG.md` print the same text the check enforces.
pub(super) trait Rule<T: ?Sized> {
    /// Whether `v` is allowed.
    fn holds(&self, v: &T) -> bool;
    /// What is allowed, in words.
    fn text(&self) -> String;
}

/// Any value the key's type can hold; the text lists them.
pub(super) struct Any(pub(super) &'static str);

impl<T: ?Sized> Rule<T> for Any {
    fn holds(&self, _: &T) -> bool {
        true
    }
    fn text(&self) -> String {
        self.0.into()
    }
}

/// A finite real above 0.
pub(super) struct Positive;

impl Rule<f64> for Positive {
    fn holds(&self, v: &f64) -> bool {
        positive(*v)
    }
    fn text(&self) -> String {
        "> 0".into()
    }
}

/// A finite real at or above 0.
pub(super) struct NonNegative;

impl Rule<f64> for NonNegative {
    fn holds(&self, v: &f64) -> bool {
        non_negative(*v)
    }
    fn text(&self) -> String {
        ">= 0".into()
    }
}

impl<const N: usize> Rule<[f64; N]> for NonNegative {
    fn holds(&self, v: &[f64; N]) -> bool {
        v.iter().all(|&x| non_negative(x))
    }
    fn text(&self) -> String {
        "each >= 0".into()
    }
}

/// A real above 0, infinity included (a bound that may be off).
pub(super) struct PositiveOrInf;

impl Rule<f64> for PositiveOrInf {
    fn holds(&self, v: &f64) -> bool {
        *v > 0.0
    }
    fn text(&self) -> String {
        "> 0 or inf".into()
    }
}

/// A finite real, or -inf (a floor that may be off).
pub(super) struct FiniteOrNegInf;

impl Rule<f64> for FiniteOrNegInf {
    fn holds(&self, v: &f64) -> bool {
        !v.is_nan() && *v < f64::INFINITY
    }
    fn text(&self) -> String {
        "finite or -inf".into()
    }
}

/// Finite reals: a number, or every entry of an array.
pub(super) struct Finite;

impl Rule<f64> for Finite {
    fn holds(&self, v: &f64) -> bool {
        v.is_finite()
    }
    fn text(&self) -> String {
        "finite".into()
    }
}

impl Rule<Vec<f64>> for Finite {
    fn holds(&self, v: &Vec<f64>) -> bool {
        v.iter().all(|x| x.is_finite())
    }
    fn text(&self) -> String {
        "finite".into()
    }
}

impl<const N: usize> Rule<[f64; N]> for Finite {
    fn holds(&self, v: &[f64; N]) -> bool {
        v.iter().all(|x| x.is_finite())
    }
    fn text(&self) -> String {
        "finite".into()
    }
}

/// A real in an interval, each end open or closed; `hi_name` writes the upper
/// end as a word (`pi`).
pub(super) struct Interval {
    lo: f64,
    hi: f64,
    lo_open: bool,
    hi_open: bool,
    hi_name: Option<&'static str>,
}

impl Interval {
    /// [lo, hi].
    pub(super) const fn closed(lo: f64, hi: f64) -> Interval {
        Interval {
            lo,
            hi,
            lo_open: false,
            hi_open: false,
            hi_name: None,
        }
    }

    /// (lo, hi].
    pub(super) const fn open_closed(lo: f64, hi: f64) -> Interval {
        Interval {
            lo_open: true,
            ..Interval::closed(lo, hi)
        }
    }

    /// [lo, hi).
    pub(super) const fn closed_open(lo: f64, hi: f64) -> Interval {
        Interval {
            hi_open: true,
            ..Interval::closed(lo, hi)
        }
    }

    /// [0, 1): a relative error `x`, the factor in [1 - x, 1 + x] kept > 0.
    pub(super) const FRACTION: Interval = Interval::closed_open(0.0, 1.0);

    /// [0, π]: a rotation angle.
    pub(super) const ANGLE: Interval = Interval {
        hi_name: Some("pi"),
        ..Interval::closed(0.0, std::f64::consts::PI)
    };
}

impl Rule<f64> for Interval {
    fn holds(&self, v: &f64) -> bool {
        let above = if self.lo_open {
            *v > self.lo
        } else {
            *v >= self.lo
        };
        let below = if self.hi_open {
            *v < self.hi
        } else {
            *v <= self.hi
        };
        above && below
    }
    fn text(&self) -> String {
        let hi = self
            .hi_name
            .map_or_else(|| self.hi.to_string(), str::to_string);
        format!(
            "in {}{}, {hi}{}",
            if self.lo_open { '(' } else { '[' },
            self.lo,
            if self.hi_open { ')' } else { ']' }
        )
    }
}

/// A count: the integer types of the config.
pub(super) trait Count: Copy {
    fn get(self) -> u64;
}

impl Count for u32 {
    fn get(self) -> u64 {
        u64::from(self)
    }
}

impl Count for u64 {
    fn get(self) -> u64 {
        self
    }
}

impl Count for usize {
    fn get(self) -> u64 {
        self as u64
    }
}

/// A count of at least this.
pub(super) struct AtLeast(pub(super) u64);

impl<T: Count> Rule<T> for AtLeast {
    fn holds(&self, v: &T) -> bool {
        v.get() >= self.0
    }
    fn text(&self) -> String {
        format!(">= {}", self.0)
    }
}

/// A count from `.0` to `.1`, both included.
pub(super) struct Between(pub(super) u64, pub(super) u64);

impl<T: Count> Rule<T> for Between {
    fn holds(&self, v: &T) -> bool {
        (self.0..=self.1).contains(&v.get())
    }
    fn text(&self) -> String {
        let word = if self.1 == self.0 + 1 { "or" } else { "to" };
        format!("{} {word} {}", self.0, self.1)
    }
}

/// A rule of its own: the check and its words, side by side in one value.
pub(super) struct Named<T: ?Sized + 'static>(pub(super) fn(&T) -> bool, pub(super) &'static str);

impl<T: ?Sized> Rule<T> for Named<T> {
    fn holds(&self, v: &T) -> bool {
        (self.0)(v)
    }
    fn text(&self) -> String {
        self.1.into()
    }
}

/// On / off.
pub(super) const BOOL: Any = Any("true or false");

/// Reaction-wheel joint names: three or more, none empty.
pub(super) const WHEELS: Named<Vec<String>> = Named(
    |x| x.len() >= 3 && x.iter().all(|n| !n.is_empty()),
    "3 or more joints of the robot on the base, axes spanning 3-D",
);

/// Arm joint names: one or more, none empty.
pub(super) const ARM: Named<Vec<String>> = Named(
    |x| !x.is_empty() && x.iter().all(|n| !n.is_empty()),
    "1 or more joints of the robot that move task.tool_frame",
);

/// Loosest first: each multiple finite, above 1 and below the one before.
pub(super) const STAGES: Named<Vec<f64>> = Named(
    |x| x.iter().all(|m| m.is_finite() && *m > 1.0) && x.windows(2).all(|w| w[1] < w[0]),
    "each finite and > 1, each below the one before",
);

/// The default of a parameter as TOML text.
pub(super) fn toml_text<T: Serialize>(value: &T) -> String {
    // A bare value is not a TOML document: serialize it as `v = ...`.
    #[derive(Serialize)]
    struct One<'a, T: Serialize> {
        v: &'a T,
    }
    toml::to_string(&One { v: value })
        .map(|s| s.trim_start_matches("v = ").trim().to_string())
        .unwrap_or_else(|_| "?".into())
}
