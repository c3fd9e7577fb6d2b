//! The TOML schema as typed serde structs; `deny_unknown_fields` makes a misspelt key an error
//! with its position. Range and consistency checks come after, in `config.rs`.

use std::fmt;

use serde::de::{self, MapAccess, SeqAccess, Visitor};
use serde::Deserialize;

/// The whole file as written.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawConfig {
    pub name: String,
    pub output: String,
    #[serde(default = "default_threads")]
    pub threads: i64,
    #[serde(default)]
    pub runtime: Option<String>,
    pub episode_length: i64,
    pub seeds: RawSeeds,
    #[serde(rename = "env")]
    pub envs: Vec<RawEnv>,
    #[serde(rename = "decoder")]
    pub decoders: Vec<RawDecoder>,
    #[serde(default)]
    pub sweep: toml::Table,
    #[serde(default)]
    pub report: RawReport,
}

fn default_threads() -> i64 {
    1
}

/// One `[[env]]` entry: an environment and the model that plans in it.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawEnv {
    pub id: String,
    pub model: String,
    pub dataset: Option<String>,
    #[serde(default)]
    pub params: toml::Table,
}

/// One `[[decoder]]` entry.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawDecoder {
    pub name: String,
    pub kind: String,
    #[serde(default)]
    pub params: toml::Table,
    #[serde(default)]
    pub seeds: Option<RawSeeds>,
}

/// The `[report]` table.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawReport {
    pub baseline: Option<String>,
    #[serde(default = "default_bootstrap")]
    pub bootstrap_samples: i64,
    #[serde(default = "default_confidence")]
    pub confidence: f64,
    #[serde(default)]
    pub seed: i64,
}

impl Default for RawReport {
    fn default() -> Self {
        RawReport {
            baseline: None,
            bootstrap_samples: default_bootstrap(),
            confidence: default_confidence(),
            seed: 0,
        }
    }
}

fn default_bootstrap() -> i64 {
    10_000
}

fn default_confidence() -> f64 {
    0.95
}

/// `seeds = [0, 1, 2]` or `seeds = { start = 0, count = 30 }`.
#[derive(Debug)]
pub(crate) enum RawSeeds {
    List(Vec<i64>),
    Range { start: i64, count: i64 },
}

impl<'de> Deserialize<'de> for RawSeeds {
    fn deserialize<D: de::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(SeedsVisitor)
    }
}

struct SeedsVisitor;

impl<'de> Visitor<'de> for SeedsVisitor {
    type Value = RawSeeds;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("an array of integers, or a table { start = INT, count = INT }")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<RawSeeds, A::Error> {
        let mut seeds = Vec::new();
        while let Some(s) = seq.next_element::<i64>()? {
            seeds.push(s);
        }
        Ok(RawSeeds::List(seeds))
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<RawSeeds, A::Error> {
        let (mut start, mut count) = (None, None);
        while let Some(key) = map.next_key::<String>()? {
            match key.as_str() {
                "start" => start = Some(map.next_value::<i64>()?),
                "count" => count = Some(map.next_value::<i64>()?),
                other => return Err(de::Error::unknown_field(other, &["start", "count"])),
            }
        }
        Ok(RawSeeds::Range {
            start: start.unwrap_or(0),
            count: count.ok_or_else(|| de::Error::missing_field("count"))?,
        })
    }
}

/// Every key the schema accepts, as dotted paths (`decoder.params` is open: its keys belong
/// to each decoder kind). The config reference is tested against this list.
pub const SCHEMA_KEYS: &[&str] = &[
    "name",
    "output",
    "threads",
    "runtime",
    "episode_length",
    "seeds",
    "seeds.start",
    "seeds.count",
    "env",
    "env.id",
    "env.model",
    "env.dataset",
    "env.params",
    "decoder",
    "decoder.name",
    "decoder.kind",
    "decoder.params",
    "decoder.seeds",
    "decoder.seeds.start",
    "decoder.seeds.count",
    "sweep",
    "report",
    "report.baseline",
    "report.bootstrap_samples",
    "report.confidence",
    "report.seed",
];
