//! Services die with the supervisor, however it dies.
//!
//! Each service runs in a process group of its own and gets SIGTERM when the supervisor dies
//! (`PR_SET_PDEATHSIG`), but helpers a service started (its children: a Python interpreter's
//! workers, a `gst-launch` pipeline) would outlive a supervisor killed by SIGKILL, reparented to
//! init. The reaper is a small process the supervisor starts first: the supervisor tells it each
//! service's process group as it starts (and forgets it once the group is gone) through a pipe
//! only the supervisor holds. When that pipe closes without the supervisor's `done` (the
//! supervisor died, by any signal), the reaper sends SIGTERM to every group it still knows,
//! then SIGKILL three seconds later. It is `/bin/sh` running [`SCRIPT`], in a process group of
//! its own so a Ctrl-C in the terminal does not reach it.

use std::io::Write;
use std::os::unix::process::CommandExt;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::Mutex;

/// The reaper's program: `+PGID` watches a group, `-PGID` forgets it, `done` ends it quietly;
/// end of input without `done` kills every group it watches.
pub const SCRIPT: &str = r#"trap '' INT HUP
groups=""
while read -r line; do
  case "$line" in
    done) exit 0 ;;
    +*) groups="$groups ${line#+}" ;;
    -*) keep=""; for g in $groups; do [ "$g" = "${line#-}" ] || keep="$keep $g"; done; groups=$keep ;;
  esac
done
[ -z "$groups" ] && exit 0
for g in $groups; do kill -TERM "-$g" 2>/dev/null; done
sleep 3
for g in $groups; do kill -KILL "-$g" 2>/dev/null; done
"#;

/// The supervisor's end of the reaper.
#[derive(Debug)]
pub struct Reaper {
    stdin: Mutex<Option<ChildStdin>>,
    child: Mutex<Child>,
}

impl Reaper {
    /// Starts the reaper.
    ///
    /// # Errors
    /// `/bin/sh` could not be started.
    pub fn start() -> std::io::Result<Self> {
        let mut child = Command::new("/bin/sh")
            .args(["-c", SCRIPT])
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .process_group(0)
            .spawn()?;
        let stdin = child.stdin.take();
        Ok(Self {
            stdin: Mutex::new(stdin),
            child: Mutex::new(child),
        })
    }

    fn tell(&self, line: &str) {
        let mut stdin = self
            .stdin
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        // A reaper that is gone cannot be told; the supervisor's own stop still works.
        if let Some(s) = stdin.as_mut() {
            let _ = writeln!(s, "{line}");
            let _ = s.flush();
        }
    }

    /// Watches the process group `pgid` (a service's process just started).
    pub fn watch(&self, pgid: u32) {
        self.tell(&format!("+{pgid}"));
    }

    /// Forgets the process group `pgid` (its processes are gone, its id may be reused).
    pub fn forget(&self, pgid: u32) {
        self.tell(&format!("-{pgid}"));
    }

    /// Ends the reaper: without killing anything when the supervisor stopped every service
    /// itself (`all_stopped`); otherwise the reaper kills the groups it still watches, as if the
    /// supervisor had died (a service it gave up on).
    pub fn release(&self, all_stopped: bool) {
        if all_stopped {
            self.tell("done");
        }
        let stdin = self
            .stdin
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .take();
        drop(stdin);
        let _ = self
            .child
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .wait();
    }
}
