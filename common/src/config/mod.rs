//! The run config (`configs/*.toml`): physics, task, action scaling, reward,
//! resets, observation, the learner (`[ppo]`) and the model-based baseline
//! controller (`[baseline]`), in one [`RunConfig`].
//!
//! Every parameter is declared once, in a `section!` table below: its name,
//! type, default, unit, valid range and doc. From that one declaration come the
//! struct field (with its doc), `Default`, the range check of
//! [`RunConfig::validate`], the per-file patch that `extends` merges, and the
//! reference table [`RunConfig::reference`] (`docs/CONFIG.md`, checked by a test).
//!
//! A file is parsed once, into a patch (every key optional, unknown keys and
//! wrong types are errors naming the file, key and line); `extends` chains are
//! applied base first; the merged config is validated once.
//!
//! By role: the errors (`error`), the rules (`rules`), the `section!` macro
//! (`section`), every section (`sections`), the whole config and the rules
//! between keys (`run`), loading (`load`), the reference (`reference`).

mod bodies;
mod error;
mod load;
mod reference;
mod rules;
mod run;
mod section;
mod sections;
#[cfg(test)]
mod tests;

pub use error::ConfigError;
pub use rules::ParamDoc;
pub use run::RunConfig;
pub use sections::*;
