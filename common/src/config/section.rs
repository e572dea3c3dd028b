//! The `section!` macro: one declaration per parameter gives the struct
//! field with its doc, `Default`, the patch `extends` merges, the range
//! check and the reference row.

/// Declares one config section: the struct, its `Default`, its patch (every
/// key optional, for `extends`), its range checks and its reference rows, all
/// from one line per parameter:
///
/// ```text
/// /// doc
/// name: Type = default, "unit", rule;
/// ```
///
/// where `rule` is a [`Rule`] value (`Positive`, `AtLeast(1)`, ...): the one
/// statement of what the key allows, as a check and as text.
///
/// ```text
/// ```
macro_rules! section {
    (
        $(#[doc = $sdoc:literal])*
        $table:literal $name:ident / $patch:ident {
            $(
                $(#[doc = $doc:literal])*
                $field:ident : $ty:ty = $default:expr, $unit:literal, $rule:expr;
            )*
        }
    ) => {
        $(#[doc = $sdoc])*
        #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
        #[serde(deny_unknown_fields, default)]
        pub struct $name {
            $(
                $(#[doc = $doc])*
                #[doc = concat!("\n\nUnit: ", $unit, ". Valid: `", stringify!($rule), "`.")]
                pub $field: $ty,
            )*
        }

        impl Default for $name {
            fn default() -> Self {
                Self { $($field: $default,)* }
            }
        }

        /// The keys one file sets in this section.
        #[derive(Clone, Debug, Default, Deserialize)]
        #[serde(deny_unknown_fields)]
        pub(super) struct $patch {
            $(pub(super) $field: Option<$ty>,)*
        }

        impl $name {
            /// Overrides the keys `patch` sets.
            pub(super) fn apply(&mut self, patch: $patch) {
                $(if let Some(v) = patch.$field {
                    self.$field = v;
                })*
            }

            /// Checks each parameter's range; the first violation is the error.
            pub(super) fn check_ranges(&self) -> Result<(), ConfigError> {
                $({
                    let rule = $rule;
                    check(
                        Rule::<$ty>::holds(&rule, &self.$field),
                        concat!($table, ".", stringify!($field)),
                        &self.$field,
                        Rule::<$ty>::text(&rule),
                    )?;
                })*
                Ok(())
            }

            /// The reference rows of this section.
            pub(super) fn params() -> Vec<ParamDoc> {
                let d = Self::default();
                vec![$(ParamDoc {
                    key: concat!($table, ".", stringify!($field)),
                    unit: $unit,
                    default: toml_text(&d.$field),
                    valid: Rule::<$ty>::text(&{ $rule }),
                    doc: [$($doc),*].iter().map(|l| l.trim()).collect::<Vec<_>>().join(" "),
                },)*]
            }
        }
    };
}

pub(super) use section;
