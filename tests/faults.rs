//! `touchdown faults`: faults injected into whole lockstep landings, through the real
//! pipeline and the daemon's MAVLink receive path.
#![cfg(feature = "sim")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::Command;

use serde_json::Value;

#[test]
fn every_fault_kind_is_met_as_in_flight_and_no_rule_breaks() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_touchdown"))
        .args([
            "faults",
            "--episodes",
            "9",
            "--seed",
            "1",
            "--workers",
            "2",
            "--json",
        ])
        .arg("--out")
        .arg(dir.path())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    let report: Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    assert_eq!(report["episodes"], 9, "{report:#}");
    for rule in ["errors", "panics", "off_pad_without_reason", "lost_logs"] {
        assert_eq!(report[rule], 0, "{rule}: {report:#}");
    }
    // Seeds 1–9 give every kind as their first fault (seed mod 9).
    assert_eq!(
        report["by_kind"].as_object().unwrap().len(),
        9,
        "{report:#}"
    );
    let records = std::fs::read_to_string(dir.path().join("faults-seed1-n9.jsonl")).unwrap();
    let episodes: Vec<Value> = records
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(episodes.len(), 9);
    let only = |kind: &str| {
        episodes
            .iter()
            .filter(|e| {
                let f = e["faults"].as_array().unwrap();
                f.len() == 1 && f[0]["kind"] == kind
            })
            .collect::<Vec<_>>()
    };
    // A single lost heartbeat and spoofed frames change nothing: landed on the pad.
    for kind in ["lost_heartbeat", "spoof"] {
        let es = only(kind);
        assert!(!es.is_empty(), "no episode with only {kind}");
        for e in es {
            assert_eq!(e["on_pad"], true, "{kind}: {e:#}");
        }
    }
    for e in only("spoof") {
        assert!(e["impostors_ignored"].as_u64().unwrap() > 0, "{e:#}");
    }
    // A takeover hands the vehicle over: yielded, with the reason.
    for e in episodes.iter().filter(|e| {
        e["faults"]
            .as_array()
            .unwrap()
            .iter()
            .any(|f| f["kind"] == "pilot_takeover")
    }) {
        let reason = e["reason"].as_str().unwrap();
        assert!(reason.contains("pilot took over"), "{e:#}");
        let record = e["record"].to_string();
        assert!(record.contains("daemon: takeover"), "{record}");
    }
}
