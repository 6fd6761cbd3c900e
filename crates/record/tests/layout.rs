//! configs/foxglove-layout.json: well formed, and every topic it shows is one the recorder
//! writes on.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeSet;
use std::path::Path;

use record::{frames, topics};
use serde_json::Value;

const TOPICS: [&str; 11] = [
    topics::CAMERA_IMAGE,
    topics::CAMERA_ANNOTATIONS,
    topics::PIPELINE_INPUT,
    topics::PIPELINE_OBSERVATION,
    topics::PIPELINE_TRACK,
    topics::PIPELINE_COMMAND,
    topics::PIPELINE_PHASE,
    topics::SIM_TRUTH,
    topics::SIM_EVENTS,
    topics::TF,
    topics::SCENE,
];

fn layout() -> Value {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/foxglove-layout.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Panel ids at the leaves of the layout tree.
fn leaves(node: &Value, out: &mut BTreeSet<String>) {
    match node {
        Value::String(id) => {
            out.insert(id.clone());
        }
        Value::Object(split) => {
            assert!(
                matches!(split["direction"].as_str(), Some("row" | "column")),
                "{split:?}"
            );
            leaves(&split["first"], out);
            leaves(&split["second"], out);
        }
        other => panic!("unexpected layout node {other}"),
    }
}

/// The topic a message path starts with.
fn topic_of(path: &str) -> &str {
    path.split_once('.').map_or(path, |(topic, _)| topic)
}

#[test]
fn the_layout_shows_what_the_recorder_writes() {
    let layout = layout();
    let configs = layout["configById"].as_object().unwrap();
    let mut shown = BTreeSet::new();
    leaves(&layout["layout"], &mut shown);
    let configured: BTreeSet<String> = configs.keys().cloned().collect();
    assert_eq!(shown, configured, "panels in the tree vs panels configured");

    let image = &configs["Image!camera"]["imageMode"];
    assert_eq!(image["imageTopic"], topics::CAMERA_IMAGE);
    assert_eq!(
        image["annotations"][topics::CAMERA_ANNOTATIONS]["visible"],
        true
    );

    let three_d = &configs["3D!scene"];
    assert_eq!(three_d["topics"][topics::SCENE]["visible"], true);
    assert_eq!(three_d["topics"][topics::TF]["visible"], true);
    assert_eq!(three_d["followTf"], frames::BODY);
    assert_eq!(three_d["layers"]["grid"]["frameId"], frames::MAP);

    let mut plotted = 0;
    for (id, config) in configs {
        let Some(paths) = config["paths"].as_array() else {
            continue;
        };
        assert!(!paths.is_empty(), "{id}");
        for path in paths {
            let value = path["value"].as_str().unwrap();
            assert!(
                TOPICS.contains(&topic_of(value)),
                "{id}: {value} is on no recorded topic"
            );
            assert_eq!(path["timestampMethod"], "receiveTime", "{id}: {value}");
            plotted += 1;
        }
    }
    assert!(plotted >= 10, "{plotted} paths");
    for id in ["Plot!error", "Plot!commands", "Plot!altitude"] {
        assert!(configs.contains_key(id), "{id} missing");
    }
}
