//! The Kubernetes manifests (issue 22): no cluster runs here, so they are validated against the
//! Kubernetes API schema with `kubernetes-validate` (PyPI, in the test venv), which must also
//! refuse a broken copy, and their settings are checked against what mm reads: the shard count
//! the Job runs equals the one mm is told, exit 1 and 2 fail an index without retries, the
//! reports go to the volume the merge reads.
//!
//! Skipped without the venv's Python (`MM_PYTHON`); under `MM_REQUIRE_PYTHON=1` that fails.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

/// The Kubernetes release whose schema the manifests are held to.
const KUBERNETES: &str = "1.33.0";

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn python() -> Option<PathBuf> {
    match std::env::var_os("MM_PYTHON") {
        Some(p) => Some(PathBuf::from(p)),
        None => {
            let required = std::env::var("MM_REQUIRE_PYTHON").is_ok_and(|v| v == "1");
            assert!(
                !required,
                "MM_REQUIRE_PYTHON=1 but MM_PYTHON is unset (tools/test sets both)"
            );
            eprintln!("skipped: MM_PYTHON is unset (tools/test makes the venv)");
            None
        }
    }
}

/// `kubernetes-validate --strict` of one file: (passed, what it said).
fn validate(python: &Path, file: &Path) -> (bool, String) {
    let o = Command::new(python)
        .args([
            "-m",
            "kubernetes_validate",
            "--strict",
            "--kubernetes-version",
            KUBERNETES,
        ])
        .arg(file)
        .output()
        .unwrap();
    (
        o.status.success(),
        format!(
            "{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        ),
    )
}

/// The YAML documents of a file, as JSON (PyYAML, which kubernetes-validate reads them with).
fn documents(python: &Path, file: &Path) -> Vec<Value> {
    let o = Command::new(python)
        .args([
            "-c",
            "import json, sys, yaml; print(json.dumps(list(yaml.safe_load_all(open(sys.argv[1])))))",
        ])
        .arg(file)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

#[test]
fn the_kubernetes_manifests_validate_and_say_what_mm_reads() {
    let Some(python) = python() else { return };
    let dir = root().join("tools/k8s");
    for name in ["sweep-job.yaml", "merge-job.yaml", "reports-pvc.yaml"] {
        let (ok, said) = validate(&python, &dir.join(name));
        assert!(ok, "{name}: {said}");
    }
    // The validator is not a formality: a misspelt field and a wrong type are refused.
    let scratch = std::env::temp_dir().join(format!("mm-k8s-{}", std::process::id()));
    std::fs::create_dir_all(&scratch).unwrap();
    let text = std::fs::read_to_string(dir.join("sweep-job.yaml")).unwrap();
    for (from, to) in [
        ("backoffLimitPerIndex:", "backoffLimitPerIndx:"),
        ("completions: 4", "completions: four"),
    ] {
        let broken = scratch.join("broken.yaml");
        std::fs::write(&broken, text.replacen(from, to, 1)).unwrap();
        let (ok, said) = validate(&python, &broken);
        assert!(!ok, "kubernetes-validate passed a manifest with `{to}`: {said}");
    }
    let _ = std::fs::remove_dir_all(&scratch);

    let job = &documents(&python, &dir.join("sweep-job.yaml"))[0];
    let spec = &job["spec"];
    assert_eq!(spec["completionMode"], "Indexed");
    let completions = spec["completions"].as_u64().unwrap();
    assert!(spec["backoffLimitPerIndex"].as_u64().unwrap() >= 1);
    let pod = &spec["template"]["spec"];
    assert_eq!(pod["restartPolicy"], "Never", "podFailurePolicy needs it");
    let container = &pod["containers"][0];
    let env = |name: &str| {
        container["env"]
            .as_array()
            .unwrap()
            .iter()
            .find(|e| e["name"] == name)
            .cloned()
            .unwrap_or_else(|| panic!("no {name} in the container's env"))
    };
    // mm's count is the Job's, and the index is the completion index.
    assert_eq!(env("MM_SHARD_COUNT")["value"], completions.to_string());
    assert_eq!(
        env("SHARD")["valueFrom"]["fieldRef"]["fieldPath"],
        "metadata.annotations['batch.kubernetes.io/job-completion-index']"
    );
    let rules = spec["podFailurePolicy"]["rules"].as_array().unwrap();
    let fail_index = rules.iter().find(|r| r["action"] == "FailIndex").unwrap();
    assert_eq!(fail_index["onExitCodes"]["containerName"], container["name"]);
    assert_eq!(fail_index["onExitCodes"]["operator"], "In");
    assert_eq!(fail_index["onExitCodes"]["values"], serde_json::json!([1, 2]));
    assert!(rules
        .iter()
        .any(|r| r["action"] == "Ignore" && r["onPodConditions"][0]["type"] == "DisruptionTarget"));
    let command: Vec<&str> = container["command"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert_eq!(command[0], "mm-sweep");
    let after = |flag: &str| command[command.iter().position(|c| *c == flag).unwrap() + 1];
    let mount = container["volumeMounts"][0]["mountPath"].as_str().unwrap();
    assert!(after("--resume").starts_with(mount) && after("--resume").ends_with("$(SHARD)"));
    assert!(after("--report").starts_with(&format!("{mount}/reports/")));
    assert!(
        root().join(command[1]).is_file(),
        "the sweep {} is in the checkout",
        command[1]
    );
    // The command's flags are mm-sweep's own.
    let help = Command::new(env!("CARGO_BIN_EXE_mm-sweep"))
        .arg("--help")
        .output()
        .unwrap();
    let help = String::from_utf8_lossy(&help.stdout);
    for flag in command.iter().filter(|c| c.starts_with("--")) {
        assert!(help.contains(flag), "mm-sweep has no {flag}");
    }

    let claim = pod["volumes"][0]["persistentVolumeClaim"]["claimName"].clone();
    let pvc = &documents(&python, &dir.join("reports-pvc.yaml"))[0];
    assert_eq!(pvc["metadata"]["name"], claim);
    assert_eq!(pvc["spec"]["accessModes"], serde_json::json!(["ReadWriteMany"]));
    let merge = &documents(&python, &dir.join("merge-job.yaml"))[0];
    let merge_pod = &merge["spec"]["template"]["spec"];
    assert_eq!(
        merge_pod["volumes"][0]["persistentVolumeClaim"]["claimName"],
        claim
    );
    let merge_command = merge_pod["containers"][0]["command"].to_string();
    assert!(
        merge_command.contains("mm-sweep merge")
            && merge_command.contains(&format!("{mount}/reports/shard-*.json"))
    );
}
