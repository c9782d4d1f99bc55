//! `agtrl train --tag-shaping/--warm-start` and `agtrl compare-scripted` end to end: the
//! flags land in config.json, bad values are refused, old config.json files still load.

use std::path::PathBuf;
use std::process::Output;

mod common;
use common::agtrl;

fn tmp(name: &str) -> PathBuf {
    common::tmp("tagcli", name)
}

fn tiny_tag(out: &str, extra: &[&str]) -> Output {
    let mut args = vec![
        "train",
        "--env",
        "tag",
        "--steps",
        "50",
        "--n-envs",
        "2",
        "--eval-episodes",
        "2",
        "--quiet",
        "--out",
        out,
    ];
    args.extend_from_slice(extra);
    agtrl(&args)
}

#[test]
fn shaping_and_warm_start_flags_land_in_config_json() {
    let dir = tmp("flags");
    let out = dir.to_str().unwrap();
    let o = tiny_tag(
        out,
        &[
            "--tag-shaping",
            "0.1",
            "--warm-start",
            "chase",
            "--bc-episodes",
            "4",
            "--bc-epochs",
            "1",
            "--bc-noise",
            "0.3",
            "--bc-lr",
            "0.002",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("warm start"), "{stdout}");
    let cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
    assert_eq!(cfg["tag_shaping"], 0.1);
    let ws = &cfg["warm_start"];
    assert_eq!(
        (
            ws["teacher"].as_str(),
            ws["episodes"].as_u64(),
            ws["epochs"].as_u64()
        ),
        (Some("chase"), Some(4), Some(1))
    );
    assert_eq!(
        (ws["noise"].as_f64(), ws["lr"].as_f64()),
        (Some(0.3), Some(0.002))
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("warm_start.json")).unwrap())
            .unwrap();
    assert_eq!(report["train_samples"], 3 * 25 * 3);
    assert_eq!(report["train_loss"].as_array().unwrap().len(), 2);

    // The same-episodes comparison on that run.
    let json = dir.join("cmp.json");
    let o = agtrl(&[
        "compare-scripted",
        "--run",
        out,
        "--episodes",
        "20",
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("| tag | chase |"), "{stdout}");
    let c: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(c["rows"].as_array().unwrap().len(), 4);
    assert_eq!(c["episodes"], 20);

    // Without the flag, a tag run trains with the default shaping 0.1, no warm start.
    let plain = tmp("default");
    let o = tiny_tag(plain.to_str().unwrap(), &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let c: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(plain.join("config.json")).unwrap()).unwrap();
    assert_eq!(c["tag_shaping"], 0.1);
    assert!(c["warm_start"].is_null());
    assert!(!plain.join("warm_start.json").exists());
    let _ = std::fs::remove_dir_all(&plain);
    assert_eq!(
        agtrl_train::config::TrainConfig::new("spread", 1, 1).tag_shaping,
        None
    );

    // A config.json from before these fields existed still loads.
    let mut old = cfg.clone();
    let m = old.as_object_mut().unwrap();
    m.remove("tag_shaping");
    m.remove("warm_start");
    let old: agtrl_train::config::TrainConfig = serde_json::from_value(old).unwrap();
    assert_eq!((old.tag_shaping, old.warm_start), (None, None));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_shaping_and_warm_start_settings_are_refused() {
    let cases: [(&str, &[&str], &str); 5] = [
        ("neg", &["--tag-shaping=-1"], "tag_shaping"),
        ("orphan", &["--bc-episodes", "4"], "--warm-start"),
        ("teacher", &["--warm-start", "greedy"], "chase"),
        (
            "noise",
            &["--warm-start", "chase", "--bc-noise", "2"],
            "--bc-noise",
        ),
        (
            "few",
            &["--warm-start", "chase", "--bc-episodes", "1"],
            "--bc-episodes",
        ),
    ];
    for (name, extra, needle) in cases {
        let dir = tmp(name);
        let o = tiny_tag(dir.to_str().unwrap(), extra);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{name}");
        assert!(err.contains(needle), "{name}: {err}");
        let _ = std::fs::remove_dir_all(&dir);
    }
    let dir = tmp("spread");
    let o = agtrl(&[
        "train",
        "--env",
        "spread",
        "--steps",
        "50",
        "--warm-start",
        "chase",
        "--quiet",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--env tag"));
    let o = agtrl(&[
        "compare-scripted",
        "--run",
        dir.to_str().unwrap(),
        "--episodes",
        "0",
    ]);
    assert!(!o.status.success());
}
