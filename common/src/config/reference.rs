//! The reference of every parameter ([`RunConfig::reference`], `docs/CONFIG.md`).

use super::rules::ParamDoc;
use super::sections::*;
use super::RunConfig;

impl RunConfig {
    /// Every parameter, section by section, in declaration order.
    pub fn params() -> Vec<ParamDoc> {
        [
            PhysicsSection::params(),
            TaskSection::params(),
            ActionSection::params(),
            RewardSection::params(),
            ResetSection::params(),
            TargetSection::params(),
            ObservationSection::params(),
            RobotSection::params(),
            SensingSection::params(),
            ContactSection::params(),
            ClientSection::params(),
            GraspSection::params(),
            PpoSection::params(),
            BaselineSection::params(),
        ]
        .concat()
    }

    /// The reference of every parameter as Markdown (`docs/CONFIG.md`).
    pub fn reference() -> String {
        let mut out = String::from(
            "# Run config reference\n\n\
             Generated from the declarations in `common/src/config/sections.rs` (one per \
             parameter); `cargo test` checks that this file is current \
             (`RFSR_BLESS=1 cargo test -p rfsr-common config_reference` rewrites it). \
             Unknown keys, wrong types and out-of-range values are errors naming the \
             key (and file and line); omitted keys take these defaults. A file may \
             start from another with `extends = \"other.toml\"`.\n",
        );
        let mut table = "";
        for p in Self::params() {
            let section = p.key.split('.').next().unwrap_or("");
            if section != table {
                table = section;
                out.push_str(&format!(
                    "\n## `[{section}]`\n\n| key | default | unit | valid | meaning |\n|---|---|---|---|---|\n"
                ));
            }
            let key = p.key.split_once('.').map_or(p.key, |(_, k)| k);
            out.push_str(&format!(
                "| `{key}` | `{}` | {} | {} | {} |\n",
                p.default.replace('|', "\\|"),
                p.unit,
                p.valid.replace('|', "\\|"),
                p.doc.replace('|', "\\|")
            ));
        }
        out
    }
}
