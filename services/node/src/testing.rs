//! Test support for services on the runtime: hold a binary's `--describe` to the iceoryx2
//! services the running process really opens.

use std::collections::BTreeSet;
use std::io::{BufRead as _, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use breadcrumb_interfaces::process::{NAMESPACE_ENV, READY_LINE};
use breadcrumb_interfaces::topics::HEALTH;
use iceoryx2::config::Config;
use iceoryx2::prelude::{CallbackProgression, ipc};
use iceoryx2::service::Service as _;

/// Runs `binary args --describe`, then `binary args` in a namespace of its own until it is
/// ready, and compares the topics described with the services of that namespace (the health
/// topic included); stops it with SIGTERM and expects exit 0. `extra_env` is passed to both.
///
/// # Errors
/// What differs, or why the binary could not be run, as one message.
pub fn check_describe(
    binary: &Path,
    args: &[&str],
    extra_env: &[(&str, &str)],
    namespace: &str,
) -> Result<(), String> {
    let out = Command::new(binary)
        .args(args)
        .arg(crate::DESCRIBE_FLAG)
        .envs(extra_env.iter().copied())
        .output()
        .map_err(|e| format!("{}: {e}", binary.display()))?;
    if !out.status.success() {
        return Err(format!(
            "--describe exited {}: {}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let described: serde_json::Value = serde_json::from_str(text.trim())
        .map_err(|e| format!("--describe printed no JSON ({e}): {text}"))?;
    let mut want = BTreeSet::new();
    for kind in ["inputs", "outputs", "servers", "clients"] {
        for p in described[kind]
            .as_array()
            .ok_or(format!("no {kind} in {described}"))?
        {
            want.insert(p["topic"].as_str().unwrap_or_default().to_owned());
        }
    }
    want.insert(HEALTH.name.to_owned());

    let mut child = Command::new(binary)
        .args(args)
        .envs(extra_env.iter().copied())
        .env(NAMESPACE_ENV, namespace)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .map_err(|e| format!("{}: {e}", binary.display()))?;
    let mut line = String::new();
    let stdout = child.stdout.take().ok_or("no stdout")?;
    let ready = BufReader::new(stdout).read_line(&mut line).is_ok() && line.trim() == READY_LINE;
    let mut opened = BTreeSet::new();
    let prefix = format!("{namespace}/");
    if ready {
        let listed = ipc::Service::list(Config::global_config(), |s| {
            let name = s.static_details.name().to_string();
            if let Some(topic) = name.strip_prefix(&prefix) {
                // A request-response service's replies wake the clients on `<topic>/replies`.
                let topic = topic.strip_suffix("/replies").unwrap_or(topic);
                opened.insert(topic.to_owned());
            }
            CallbackProgression::Continue
        });
        if let Err(e) = listed {
            return Err(format!("cannot list the iceoryx2 services: {e:?}"));
        }
    }
    let pid = rustix::process::Pid::from_child(&child);
    let _ = rustix::process::kill_process(pid, rustix::process::Signal::TERM);
    let deadline = Instant::now() + Duration::from_secs(10);
    let status = loop {
        if let Ok(Some(s)) = child.try_wait() {
            break Some(s);
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    if !ready {
        return Err(format!("never ready (stdout {line:?})"));
    }
    if status.is_none_or(|s| !s.success()) {
        return Err(format!("did not exit 0 on SIGTERM: {status:?}"));
    }
    if opened != want {
        return Err(format!(
            "--describe says {want:?}, the process opened {opened:?}"
        ));
    }
    Ok(())
}
