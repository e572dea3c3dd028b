//! TensorBoard's event file for a run folder: the metrics' scalars, one
//! `Event` per update, so `tensorboard --logdir runs` shows every run.
//!
//! The format is TensorFlow's own: a TFRecord file (each record its length as
//! a little-endian `u64`, the masked CRC-32C of those 8 bytes, the payload,
//! the masked CRC-32C of the payload) of `tensorflow.Event` protobuf messages,
//! written with prost from the fields of `event.proto` and `summary.proto`
//! this file needs (numbered below as there). The first event names the file
//! version; each later one carries one update's scalars as `simple_value`s
//! (float32, as PyTorch's `SummaryWriter` writes them) at step = env steps.

use anyhow::Context;
use rfsr_common::fsio::Sink;
use std::io::Write;
use std::path::{Path, PathBuf};

/// The file's name in the run folder. TensorBoard reads every file whose name
/// contains `tfevents`; one fixed name, rewritten with the run's history when a
/// run resumes (as `metrics.jsonl` is), keeps one copy of each update.
pub const FILE_NAME: &str = "events.out.tfevents.rfsr";

/// `tensorflow.Event` (event.proto): the fields written here.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Event {
    /// Seconds since the Unix epoch.
    #[prost(double, tag = "1")]
    pub wall_time: f64,
    /// The step axis (here: env steps).
    #[prost(int64, tag = "2")]
    pub step: i64,
    /// The version line of the first event.
    #[prost(string, optional, tag = "3")]
    pub file_version: Option<String>,
    /// The scalars of the other events.
    #[prost(message, optional, tag = "5")]
    pub summary: Option<Summary>,
}

/// `tensorflow.Summary` (summary.proto).
#[derive(Clone, PartialEq, prost::Message)]
pub struct Summary {
    /// One entry per scalar.
    #[prost(message, repeated, tag = "1")]
    pub value: Vec<SummaryValue>,
}

/// `tensorflow.Summary.Value`: a tag and its scalar.
#[derive(Clone, PartialEq, prost::Message)]
pub struct SummaryValue {
    /// The scalar's name, e.g. `losses/value_loss`.
    #[prost(string, tag = "1")]
    pub tag: String,
    /// Its value.
    #[prost(float, optional, tag = "2")]
    pub simple_value: Option<f32>,
}

/// TFRecord's masked CRC-32C (a CRC of data that holds CRCs is weak, so the
/// stored one is rotated and offset).
fn masked_crc(data: &[u8]) -> u32 {
    let crc = crc32c::crc32c(data);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// One TFRecord holding `payload`.
fn record(payload: &[u8]) -> Vec<u8> {
    let len = (payload.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(payload.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc(&len).to_le_bytes());
    out.extend_from_slice(payload);
    out.extend_from_slice(&masked_crc(payload).to_le_bytes());
    out
}

/// The TensorBoard tag of a metrics key: keys already grouped (`losses/…`,
/// `eval/…`) keep their name, `explained_variance` joins `losses/` (where
/// cleanrl logs it), every other key goes under `charts/`.
pub fn tag(key: &str) -> String {
    if key.contains('/') {
        key.to_string()
    } else if key == "explained_variance" {
        format!("losses/{key}")
    } else {
        format!("charts/{key}")
    }
}

/// The scalars of one metrics record (its JSON object): every number, under
/// [`tag`]; nulls (NaN: no evaluation this update) are left out.
pub fn scalars(record: &serde_json::Map<String, serde_json::Value>) -> Vec<SummaryValue> {
    record
        .iter()
        .filter_map(|(k, v)| {
            v.as_f64().map(|x| SummaryValue {
                tag: tag(k),
                simple_value: Some(x as f32),
            })
        })
        .collect()
}

/// A run folder's event file, appended one event per update.
#[derive(Debug)]
pub struct EventWriter {
    out: Sink,
    path: PathBuf,
    /// Unix seconds of the run's wall-clock zero (this session's start less
    /// the earlier sessions' seconds), so that `wall_time` = zero + `wall_s`.
    zero: f64,
}

impl EventWriter {
    /// The event file of `dir` with its version event, buffered until
    /// [`EventWriter::persist`] replaces the file with it; `before_s` is the
    /// wall-clock seconds of the run's earlier sessions.
    pub fn create(dir: &Path, before_s: f64) -> anyhow::Result<EventWriter> {
        let path = dir.join(FILE_NAME);
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64());
        let mut w = EventWriter {
            out: Sink::default(),
            path,
            zero: now - before_s,
        };
        w.append(&Event {
            wall_time: w.zero,
            step: 0,
            file_version: Some("brain.Event:2".into()),
            summary: None,
        })?;
        Ok(w)
    }

    /// Writes what is buffered as the file (atomically), then appends to it.
    pub fn persist(&mut self) -> anyhow::Result<()> {
        Ok(self.out.persist(&self.path)?)
    }

    /// Appends the scalars of one metrics record at `env_steps`, `wall_s`
    /// seconds into the run.
    pub fn write(
        &mut self,
        env_steps: u64,
        wall_s: f64,
        record: &serde_json::Map<String, serde_json::Value>,
    ) -> anyhow::Result<()> {
        self.append(&Event {
            wall_time: self.zero + wall_s,
            step: i64::try_from(env_steps).unwrap_or(i64::MAX),
            file_version: None,
            summary: Some(Summary {
                value: scalars(record),
            }),
        })
    }

    fn append(&mut self, event: &Event) -> anyhow::Result<()> {
        let payload = prost::Message::encode_to_vec(event);
        self.out
            .write_all(&record(&payload))
            .with_context(|| format!("unable to write {}", self.path.display()))
    }
}

/// Reads an event file back: its events in order, every record's two CRCs
/// checked. What the tests compare with `metrics.jsonl`.
pub fn read(path: &Path) -> anyhow::Result<Vec<Event>> {
    let bytes =
        std::fs::read(path).with_context(|| format!("unable to read {}", path.display()))?;
    let mut at = 0;
    let mut events = Vec::new();
    while at < bytes.len() {
        let bad = |what: &str| anyhow::anyhow!("{}: {what} at byte {at}", path.display());
        let head = bytes
            .get(at..at + 12)
            .ok_or_else(|| bad("a truncated record header"))?;
        let (len, crc) = head.split_at(8);
        anyhow::ensure!(
            masked_crc(len).to_le_bytes() == crc,
            bad("a record length whose CRC does not match")
        );
        let len = u64::from_le_bytes(len.try_into().expect("8 bytes"));
        let len = usize::try_from(len).map_err(|_| bad("a record length beyond memory"))?;
        let body = at + 12;
        let end = body
            .checked_add(len)
            .and_then(|e| e.checked_add(4))
            .filter(|&e| e <= bytes.len())
            .ok_or_else(|| bad("a truncated record"))?;
        let payload = &bytes[body..end - 4];
        anyhow::ensure!(
            masked_crc(payload).to_le_bytes() == bytes[end - 4..end],
            bad("a record whose CRC does not match")
        );
        events.push(
            <Event as prost::Message>::decode(payload)
                .map_err(|e| bad(&format!("not an Event ({e})")))?,
        );
        at = end;
    }
    Ok(events)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_matches_the_standard_check_value() {
        // The CRC-32C (Castagnoli) check value of "123456789" (RFC 3720 B.4).
        assert_eq!(crc32c::crc32c(b"123456789"), 0xe306_9283);
    }

    #[test]
    fn events_read_back_with_their_scalars() {
        let dir = std::env::temp_dir().join(format!("rfsr-tb-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let record: serde_json::Value = serde_json::json!({
            "update": 3, "mean_return": -12.5, "losses/value_loss": 0.25,
            "explained_variance": 0.5, "eval/success_rate": null,
        });
        let fields = record.as_object().unwrap();
        let mut w = EventWriter::create(&dir, 10.0).unwrap();
        w.persist().unwrap();
        w.write(24_576, 12.0, fields).unwrap();
        let events = read(&dir.join(FILE_NAME)).unwrap();
        assert_eq!(events.len(), 2);
        assert_eq!(events[0].file_version.as_deref(), Some("brain.Event:2"));
        assert_eq!(events[1].step, 24_576);
        assert!((events[1].wall_time - events[0].wall_time - 12.0).abs() < 1e-6);
        let got: Vec<(String, f32)> = events[1]
            .summary
            .as_ref()
            .unwrap()
            .value
            .iter()
            .map(|v| (v.tag.clone(), v.simple_value.unwrap()))
            .collect();
        let want = [
            ("charts/update", 3.0),
            ("charts/mean_return", -12.5),
            ("losses/value_loss", 0.25),
            ("losses/explained_variance", 0.5),
        ];
        let want: Vec<(String, f32)> = want.iter().map(|(t, v)| (t.to_string(), *v)).collect();
        assert_eq!(got, want);
        // A flipped payload byte is caught by the record's CRC.
        let path = dir.join(FILE_NAME);
        let mut bytes = std::fs::read(&path).unwrap();
        let n = bytes.len();
        bytes[n - 6] ^= 1;
        std::fs::write(&path, &bytes).unwrap();
        let err = read(&path).unwrap_err().to_string();
        assert!(err.contains("CRC does not match"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
