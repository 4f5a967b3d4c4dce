//! `limber batch rig IN_DIR -o OUT_DIR`: rig a whole glTF asset library.
//!
//! Contract:
//! - every `.glb` / `.gltf` file under `IN_DIR` (recursive, sorted by relative
//!   path; names starting with `.` are skipped, so are symlinked folders) is
//!   rigged with [`crate::rig::rig_one`] to `OUT_DIR/<relative>.glb` plus
//!   `OUT_DIR/<relative>.report.json` (`<relative>` without its extension);
//! - inputs are only read; `OUT_DIR` must not be `IN_DIR` or inside it
//!   (exit 2), and an output that would still land inside `IN_DIR` fails;
//! - every output, and `OUT_DIR/manifest.json` after each asset, is written
//!   atomically, so an interrupted batch leaves whole files only;
//! - the manifest records per asset its status (`done` / `failed`), the
//!   input's size and mtime, a hash of the rig settings, output paths
//!   (relative to `OUT_DIR`) with the size and FNV-1a hash of each file as
//!   written, the error message of a failure, warnings and seconds. A re-run
//!   skips assets that are `done` with the same input size, mtime and
//!   settings and whose output and report still hash as written; everything
//!   else (failed, new, changed, damaged outputs) is rigged again;
//! - nothing on disk is trusted: a manifest that cannot be read (truncated,
//!   not JSON) is rebuilt, with a warning, from the outputs and reports
//!   (an asset counts as done when its report parses, names the same
//!   settings and an input of the same size and hash as now);
//! - one batch per `OUT_DIR`: `OUT_DIR/.limber-batch.lock` holds the
//!   running batch's process id; a second batch refuses (exit 1), a lock
//!   left by a process that is gone is taken over with a warning;
//! - a failed asset leaves no output, report or empty folder behind;
//! - a bad asset is recorded as failed and the batch goes on (a panic in the
//!   core is caught and recorded too); exit status 0 when every asset is done,
//!   1 when some failed; stdout ends with `N done, M failed, K skipped`.
//!
//! Parallelism: `--jobs N` runs N worker threads over a shared queue (an
//! atomic index into the sorted list). Each asset's own stages are already
//! rayon-parallel, and all workers share rayon's one global pool (one thread
//! per core), so extra jobs do not oversubscribe the CPU: they mainly fill the
//! cores during each asset's serial stages (reading, voxelising, writing) at
//! the cost of N assets' memory at once. The default is 1; 2 to 4 helps on
//! libraries of many small assets. Results do not depend on N.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Component, Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Instant, UNIX_EPOCH};

use limber_core::io::gltf::ReadOptions;
use limber_core::pipeline::rig_from_motion as rfm;
use limber_core::{Error, Job};
use serde::{Deserialize, Serialize};

use crate::common::{load_config, usage_error, Failure, ProgressArgs, ReadArgs, SettingsArgs};
use crate::progress::{run_with_progress, Snapshot};

/// Run a pipeline over a whole library of glTF files.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Rig every .glb/.gltf under IN_DIR (recursive, sorted) to
    /// OUT_DIR/<relative path>.glb plus OUT_DIR/<relative path>.report.json.
    ///
    /// Inputs are never modified; outputs are written atomically;
    /// OUT_DIR/manifest.json records each asset (done or failed, with its
    /// error) so a re-run skips assets done with an unchanged input and
    /// config and retries failed ones. OUT_DIR must not be IN_DIR or inside
    /// it. Exit 1 if any asset failed.
    Rig(Args),
}

/// Arguments of `limber batch rig`.
#[derive(Debug, PartialEq, clap::Args)]
pub struct Args {
    /// The library to rig (searched recursively; hidden names skipped).
    #[arg(value_name = "IN_DIR")]
    pub in_dir: PathBuf,
    /// Where the rigged assets, their reports and the manifest go.
    #[arg(short, long = "output", value_name = "OUT_DIR")]
    pub out_dir: PathBuf,
    #[command(flatten)]
    pub settings: SettingsArgs,
    #[command(flatten)]
    pub read: ReadArgs,
    /// Rig N assets at once (they share one rayon pool, so more jobs mainly
    /// overlap the serial stages, and cost N times the memory).
    #[arg(short, long, value_name = "N", default_value_t = 1, value_parser = positive)]
    pub jobs: usize,
    #[command(flatten)]
    pub progress: ProgressArgs,
}

fn positive(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err(format!("--jobs needs a positive integer, got '{s}'")),
    }
}

/// Name of the manifest inside `OUT_DIR`.
const MANIFEST: &str = "manifest.json";
/// Value of the manifest's `format` field.
const FORMAT: &str = "limber-batch-rig-manifest";

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
enum Status {
    Done,
    Failed,
}

/// What identifies one version of an input file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Stamp {
    size: u64,
    /// Modification time, nanoseconds since the Unix epoch.
    mtime_ns: u64,
}

/// One asset's line in the manifest.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Entry {
    status: Status,
    input: Stamp,
    /// FNV-1a of the rig settings' JSON: other settings redo the asset.
    config_hash: String,
    /// Paths relative to `OUT_DIR`; `null` for a failed asset.
    #[serde(default)]
    output: Option<String>,
    #[serde(default)]
    report: Option<String>,
    /// Size and FNV-1a 64 hash of the output and of the report as written:
    /// a re-run redoes an asset whose files no longer match.
    #[serde(default)]
    output_file: Option<FileCheck>,
    #[serde(default)]
    report_file: Option<FileCheck>,
    #[serde(default)]
    error: Option<String>,
    #[serde(default)]
    warnings: Vec<String>,
    #[serde(default)]
    seconds: f64,
}

/// What a written file must still be.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct FileCheck {
    size: u64,
    fnv1a64: String,
}

impl FileCheck {
    fn of(path: &Path) -> Result<FileCheck, Error> {
        let bytes = fs::read(path).map_err(|e| Error::io(path, e))?;
        Ok(FileCheck {
            size: bytes.len() as u64,
            fnv1a64: fnv1a(&bytes),
        })
    }

    /// Whether `path` still holds what was written (size first, so a
    /// truncated file is found without reading it).
    fn matches(&self, path: &Path) -> bool {
        match fs::metadata(path) {
            Ok(m) if m.is_file() && m.len() == self.size => {
                FileCheck::of(path).is_ok_and(|now| now == *self)
            }
            _ => false,
        }
    }
}

#[derive(Debug, Serialize, Deserialize)]
struct Manifest {
    format: String,
    version: u32,
    /// Keyed by the input's path relative to `IN_DIR`, with `/` separators.
    assets: BTreeMap<String, Entry>,
}

impl Manifest {
    fn empty() -> Self {
        Manifest {
            format: FORMAT.to_owned(),
            version: 1,
            assets: BTreeMap::new(),
        }
    }
}

/// One input file to consider.
struct Asset {
    /// Relative to `IN_DIR`, `/`-separated (the manifest key).
    key: String,
    input: PathBuf,
    /// Relative to `OUT_DIR`.
    output_rel: String,
    report_rel: String,
}

pub fn run(args: Args) -> Result<(), Failure> {
    let in_meta = fs::metadata(&args.in_dir).map_err(|e| Error::io(&args.in_dir, e))?;
    if !in_meta.is_dir() {
        return Err(usage_error(format!(
            "{}: batch rig needs a folder as IN_DIR",
            args.in_dir.display()
        )));
    }
    let in_dir = fs::canonicalize(&args.in_dir).map_err(|e| Error::io(&args.in_dir, e))?;
    let out_resolved = resolve(&args.out_dir).map_err(|e| Error::io(&args.out_dir, e))?;
    if out_resolved.starts_with(&in_dir) {
        return Err(usage_error(format!(
            "OUT_DIR {} is IN_DIR or inside it; batch rig never writes into its input library",
            args.out_dir.display()
        )));
    }
    let config: rfm::Config = load_config(&args.settings)?;
    crate::rig::check_rig_config(&config)?;
    let config_hash = fnv1a(
        serde_json::to_string(&config)
            .map_err(|e| Error::input(format!("cannot serialise the settings: {e}")))?
            .as_bytes(),
    );

    let mut rels = Vec::new();
    collect(&in_dir, Path::new(""), &mut rels)?;
    rels.sort();

    match fs::symlink_metadata(&args.out_dir) {
        // A folder, or a symlink to one, will do.
        Ok(_) if !args.out_dir.is_dir() => {
            return Err(
                Error::io(&args.out_dir, "is not a folder; OUT_DIR must be a folder").into(),
            )
        }
        _ => {}
    }
    fs::create_dir_all(&args.out_dir).map_err(|e| Error::io(&args.out_dir, e))?;
    let out_dir = fs::canonicalize(&args.out_dir).map_err(|e| Error::io(&args.out_dir, e))?;
    let _lock = Lock::take(&out_dir)?;
    let manifest_path = out_dir.join(MANIFEST);
    limber_core::io::check_output_path(&manifest_path)?;
    let mut rebuilt = false;
    let manifest = if manifest_path.exists() {
        match limber_core::io::read_json::<Manifest>(&manifest_path) {
            Ok(m) if m.format == FORMAT => m,
            Ok(_) => {
                return Err(Error::format(format!(
                    "{}: not a batch rig manifest; remove it or pick another OUT_DIR",
                    manifest_path.display()
                ))
                .into())
            }
            Err(e) => {
                crate::progress::note(&format!(
                    "limber: warning: the manifest cannot be read ({e}); rebuilding it from the outputs and reports in {}",
                    out_dir.display()
                ));
                rebuilt = true;
                Manifest::empty()
            }
        }
    } else {
        Manifest::empty()
    };

    // Decide what to do; outputs that collide (a.glb and a.gltf) or would
    // land inside IN_DIR fail up front.
    let mut todo: Vec<Asset> = Vec::new();
    let mut up_front: Vec<(Asset, String)> = Vec::new();
    let mut skipped = 0usize;
    let mut claimed: BTreeMap<String, String> = BTreeMap::new();
    let mut recovered: BTreeMap<String, Entry> = BTreeMap::new();
    let total = rels.len();
    for rel in rels {
        let key = slash(&rel);
        let stem = rel.with_extension("");
        let output_rel = slash(&rel.with_extension("glb"));
        let report_rel = format!("{}.report.json", slash(&stem));
        let asset = Asset {
            key: key.clone(),
            input: in_dir.join(&rel),
            output_rel: output_rel.clone(),
            report_rel,
        };
        if let Some(first) = claimed.get(&output_rel) {
            let msg = format!("its output {output_rel} is already the output of {first}");
            up_front.push((asset, msg));
            continue;
        }
        claimed.insert(output_rel.clone(), key.clone());
        if out_dir.join(&output_rel).starts_with(&in_dir) {
            up_front.push((
                asset,
                format!("its output {output_rel} would land inside IN_DIR"),
            ));
            continue;
        }
        let entry = match manifest.assets.get(&key) {
            Some(e) => Some(e.clone()),
            None if rebuilt => recover_entry(&asset, &out_dir, &config_hash),
            None => None,
        };
        let unchanged = match (&entry, stamp(&asset.input)) {
            (Some(e), Ok(now)) => {
                e.status == Status::Done
                    && e.input == now
                    && e.config_hash == config_hash
                    && intact(e, &out_dir)
            }
            _ => false,
        };
        if unchanged {
            skipped += 1;
            if let Some(e) = entry {
                recovered.insert(key.clone(), e);
            }
        } else {
            if entry.as_ref().is_some_and(|e| {
                e.status == Status::Done && e.config_hash == config_hash && !intact(e, &out_dir)
            }) {
                crate::progress::note(&format!(
                    "limber: warning: {key}: its output or report was changed or damaged since it was written; rigging it again"
                ));
            }
            todo.push(asset);
        }
    }

    let mut manifest = manifest;
    manifest.assets.extend(recovered);
    let state = Mutex::new(State {
        manifest,
        done: 0,
        failed: 0,
        finished: 0,
    });
    let record = |asset: &Asset, entry: Entry| -> Result<(), Error> {
        let mut st = state.lock().unwrap_or_else(|p| p.into_inner());
        st.finished += 1;
        match &entry.status {
            Status::Done => {
                st.done += 1;
                crate::progress::note(&format!(
                    "limber: [{}/{}] {}: done in {:.1} s",
                    st.finished,
                    todo.len() + up_front.len(),
                    asset.key,
                    entry.seconds
                ));
            }
            Status::Failed => {
                st.failed += 1;
                crate::progress::note(&format!(
                    "limber: [{}/{}] {}: failed: {}",
                    st.finished,
                    todo.len() + up_front.len(),
                    asset.key,
                    entry.error.as_deref().unwrap_or("")
                ));
            }
        }
        st.manifest.assets.insert(asset.key.clone(), entry);
        limber_core::io::write_json(&manifest_path, &st.manifest)
    };

    for (asset, msg) in &up_front {
        let entry = Entry {
            status: Status::Failed,
            input: stamp(&asset.input).unwrap_or(Stamp {
                size: 0,
                mtime_ns: 0,
            }),
            config_hash: config_hash.clone(),
            output: None,
            report: None,
            output_file: None,
            report_file: None,
            error: Some(msg.clone()),
            warnings: Vec::new(),
            seconds: 0.0,
        };
        record(asset, entry)?;
    }

    let next = AtomicUsize::new(0);
    let manifest_error: Mutex<Option<Error>> = Mutex::new(None);
    let workers = args.jobs.min(todo.len()).max(1);
    // The jobs running now, for the progress line.
    let running: Mutex<Vec<(String, Arc<Job>)>> = Mutex::new(Vec::new());
    let finished = AtomicUsize::new(0);
    let source = || batch_snapshot(&running, finished.load(Ordering::SeqCst), todo.len());
    run_with_progress(&args.progress, &source, || {
        std::thread::scope(|scope| {
            for _ in 0..workers {
                scope.spawn(|| loop {
                    if manifest_error.lock().map(|e| e.is_some()).unwrap_or(true) {
                        return;
                    }
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    let Some(asset) = todo.get(i) else {
                        return;
                    };
                    let job = Arc::new(Job::new());
                    if let Ok(mut r) = running.lock() {
                        r.push((asset.key.clone(), Arc::clone(&job)));
                    }
                    let entry = rig_asset(
                        asset,
                        &out_dir,
                        &config,
                        &config_hash,
                        args.read.options(),
                        &job,
                    );
                    if let Ok(mut r) = running.lock() {
                        r.retain(|(_, j)| !Arc::ptr_eq(j, &job));
                    }
                    finished.fetch_add(1, Ordering::SeqCst);
                    if let Err(e) = record(asset, entry) {
                        // The manifest cannot be written: stop the batch.
                        if let Ok(mut slot) = manifest_error.lock() {
                            slot.get_or_insert(e);
                        }
                        return;
                    }
                });
            }
        });
        Ok(())
    })?;
    if let Some(e) = manifest_error
        .into_inner()
        .unwrap_or_else(|p| p.into_inner())
    {
        return Err(e.into());
    }
    // Written even when there was nothing to do, so the manifest always exists.
    let st = state.into_inner().unwrap_or_else(|p| p.into_inner());
    limber_core::io::write_json(&manifest_path, &st.manifest)?;
    println!(
        "{} done, {} failed, {} skipped",
        st.done, st.failed, skipped
    );
    debug_assert_eq!(st.done + st.failed + skipped, total);
    if st.failed > 0 {
        return Err(Failure {
            code: 1,
            message: format!(
                "{} of {} assets failed; their errors are in {}",
                st.failed,
                total,
                manifest_path.display()
            ),
        });
    }
    Ok(())
}

struct State {
    manifest: Manifest,
    done: usize,
    failed: usize,
    finished: usize,
}

/// Rigs one asset and returns its manifest entry; never fails or panics.
/// The batch's progress: finished assets plus the running ones' own
/// fractions, over the assets to do; the stage names the first running one.
fn batch_snapshot(
    running: &Mutex<Vec<(String, Arc<Job>)>>,
    finished: usize,
    total: usize,
) -> Snapshot {
    let running = running.lock().map(|r| r.clone()).unwrap_or_default();
    let mut sum = finished as f32;
    let mut stage = String::new();
    for (key, job) in &running {
        let snap = crate::progress::snapshot(job, &crate::rig::PHASES);
        sum += snap.overall.unwrap_or(0.0);
        if stage.is_empty() {
            stage = format!("[{}/{}] {key}: {}", finished + 1, total, snap.stage);
        }
    }
    Snapshot {
        stage,
        stage_fraction: 0.0,
        overall: (total > 0).then(|| sum / total as f32),
    }
}

/// Rigs one asset and returns its manifest entry; never fails or panics.
fn rig_asset(
    asset: &Asset,
    out_dir: &Path,
    config: &rfm::Config,
    config_hash: &str,
    read: ReadOptions,
    job: &Job,
) -> Entry {
    let start = Instant::now();
    let output = out_dir.join(&asset.output_rel);
    let report = out_dir.join(&asset.report_rel);
    // The stamp is taken before reading, so an input edited during the rig
    // is redone next time.
    let before = stamp(&asset.input);
    let mut made: Vec<PathBuf> = Vec::new();
    let result = (|| -> Result<Vec<String>, Error> {
        if let Err(e) = &before {
            return Err(e.clone());
        }
        if let Some(parent) = output.parent() {
            create_dirs(parent, &mut made)?;
        }
        match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            crate::rig::rig_one(&asset.input, &output, Some(&report), config, read, job)
        })) {
            Ok(r) => r,
            Err(p) => {
                let msg = p
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_else(|| "unknown panic".to_owned());
                Err(Error::Numerical(format!("internal error (panic): {msg}")))
            }
        }
    })();
    let seconds = start.elapsed().as_secs_f64();
    let input = before.unwrap_or(Stamp {
        size: 0,
        mtime_ns: 0,
    });
    let checks = result
        .as_ref()
        .ok()
        .map(|_| (FileCheck::of(&output), FileCheck::of(&report)));
    match (result, checks) {
        (Ok(warnings), Some((Ok(output_file), Ok(report_file)))) => Entry {
            status: Status::Done,
            input,
            config_hash: config_hash.to_owned(),
            output: Some(asset.output_rel.clone()),
            report: Some(asset.report_rel.clone()),
            output_file: Some(output_file),
            report_file: Some(report_file),
            error: None,
            warnings,
            seconds,
        },
        (result, checks) => {
            let e = match (result, checks) {
                (Err(e), _) => e,
                (Ok(_), Some((Err(e), _) | (_, Err(e)))) => e,
                _ => Error::Io("the outputs could not be read back".into()),
            };
            // Outputs of an earlier version of this asset are stale now,
            // and folders made for this one must not stay behind empty.
            let _ = fs::remove_file(&output);
            let _ = fs::remove_file(&report);
            for dir in made.iter().rev() {
                let _ = fs::remove_dir(dir);
            }
            remove_empty_parents(&output, out_dir);
            Entry {
                status: Status::Failed,
                input,
                config_hash: config_hash.to_owned(),
                output: None,
                report: None,
                output_file: None,
                report_file: None,
                error: Some(e.to_string()),
                warnings: Vec::new(),
                seconds,
            }
        }
    }
}

/// Whether a done asset's output and report still hold what was written.
fn intact(e: &Entry, out_dir: &Path) -> bool {
    let file_ok = |rel: &Option<String>, check: &Option<FileCheck>| match (rel, check) {
        (Some(rel), Some(check)) => check.matches(&out_dir.join(rel)),
        // Manifests of earlier versions recorded no hashes: the file must exist.
        (Some(rel), None) => out_dir.join(rel).is_file(),
        (None, _) => false,
    };
    file_ok(&e.output, &e.output_file) && file_ok(&e.report, &e.report_file)
}

/// An entry rebuilt from an asset's output and report when the manifest
/// was lost: done if both are there, the report parses, was made with the
/// same settings and from an input of the same size and hash as now.
fn recover_entry(asset: &Asset, out_dir: &Path, config_hash: &str) -> Option<Entry> {
    let output = out_dir.join(&asset.output_rel);
    let report_path = out_dir.join(&asset.report_rel);
    let report: serde_json::Value = limber_core::io::read_json(&report_path).ok()?;
    let settings = serde_json::to_string(report.get("config")?).ok()?;
    let config: rfm::Config = serde_json::from_str(&settings).ok()?;
    if fnv1a(serde_json::to_string(&config).ok()?.as_bytes()) != config_hash {
        return None;
    }
    let input = FileCheck::of(&asset.input).ok()?;
    let recorded = report.get("input_file")?;
    if recorded.get("size")?.as_u64()? != input.size
        || recorded.get("fnv1a64")?.as_str()? != input.fnv1a64
    {
        return None;
    }
    Some(Entry {
        status: Status::Done,
        input: stamp(&asset.input).ok()?,
        config_hash: config_hash.to_owned(),
        output: Some(asset.output_rel.clone()),
        report: Some(asset.report_rel.clone()),
        output_file: Some(FileCheck::of(&output).ok()?),
        report_file: Some(FileCheck::of(&report_path).ok()?),
        error: None,
        warnings: Vec::new(),
        seconds: 0.0,
    })
}

/// Creates `dir` and its missing parents, recording those it made.
fn create_dirs(dir: &Path, made: &mut Vec<PathBuf>) -> Result<(), Error> {
    let mut missing = Vec::new();
    let mut d = Some(dir);
    while let Some(p) = d {
        if p.as_os_str().is_empty() || p.is_dir() {
            break;
        }
        missing.push(p.to_path_buf());
        d = p.parent();
    }
    for p in missing.into_iter().rev() {
        fs::create_dir(&p).map_err(|e| Error::io(&p, e))?;
        made.push(p);
    }
    Ok(())
}

/// Removes the empty folders between `file` and `out_dir` (left by an
/// earlier, now failed, version of an asset).
fn remove_empty_parents(file: &Path, out_dir: &Path) {
    let mut d = file.parent();
    while let Some(p) = d {
        if p == out_dir || !p.starts_with(out_dir) || fs::remove_dir(p).is_err() {
            break;
        }
        d = p.parent();
    }
}

/// `OUT_DIR/.limber-batch.lock`: one batch per output folder. Holds the
/// process id; a lock whose process is gone (on Linux, no `/proc/PID`) is
/// stale and taken over with a warning. Removed when the batch ends.
struct Lock {
    path: PathBuf,
}

const LOCK: &str = ".limber-batch.lock";

impl Lock {
    fn take(out_dir: &Path) -> Result<Lock, Failure> {
        let path = out_dir.join(LOCK);
        for _ in 0..2 {
            match fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(mut f) => {
                    use std::io::Write;
                    writeln!(f, "{}", std::process::id()).map_err(|e| Error::io(&path, e))?;
                    return Ok(Lock { path });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let text = fs::read_to_string(&path).unwrap_or_default();
                    let pid = text.trim().parse::<u32>().ok();
                    if pid.is_some_and(process_alive) {
                        return Err(Failure {
                            code: 1,
                            message: format!(
                                "another batch (process {}) is writing to {}; wait for it to finish, or remove {} if it is not running",
                                pid.unwrap_or(0),
                                out_dir.display(),
                                path.display()
                            ),
                        });
                    }
                    crate::progress::note(&format!(
                        "limber: warning: removing the stale lock {} (process {} is not running)",
                        path.display(),
                        pid.map_or_else(|| "unknown".to_owned(), |p| p.to_string())
                    ));
                    fs::remove_file(&path).map_err(|e| Error::io(&path, e))?;
                }
                Err(e) => return Err(Error::io(&path, e).into()),
            }
        }
        Err(Error::io(&path, "the lock could not be taken").into())
    }
}

impl Drop for Lock {
    fn drop(&mut self) {
        let _ = fs::remove_file(&self.path);
    }
}

/// Whether a process with this id runs (Linux `/proc`; elsewhere a lock is
/// taken as live, and the message says how to remove it).
fn process_alive(pid: u32) -> bool {
    if cfg!(target_os = "linux") {
        Path::new("/proc").join(pid.to_string()).exists()
    } else {
        true
    }
}

fn stamp(path: &Path) -> Result<Stamp, Error> {
    let meta = fs::metadata(path).map_err(|e| Error::io(path, e))?;
    let mtime_ns = meta
        .modified()
        .ok()
        .and_then(|t| t.duration_since(UNIX_EPOCH).ok())
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0);
    Ok(Stamp {
        size: meta.len(),
        mtime_ns,
    })
}

/// Collects `.glb` / `.gltf` files under `root/rel`, as paths relative to
/// `root`. Hidden names (`.x`) and symlinked folders are skipped; symlinked
/// files are followed.
fn collect(root: &Path, rel: &Path, out: &mut Vec<PathBuf>) -> Result<(), Error> {
    let dir = root.join(rel);
    let entries = fs::read_dir(&dir).map_err(|e| Error::io(&dir, e))?;
    for entry in entries {
        let entry = entry.map_err(|e| Error::io(&dir, e))?;
        let name = entry.file_name();
        if name.to_string_lossy().starts_with('.') {
            continue;
        }
        let child = rel.join(&name);
        let kind = entry
            .file_type()
            .map_err(|e| Error::io(&root.join(&child), e))?;
        if kind.is_dir() {
            collect(root, &child, out)?;
        } else if kind.is_file() || (kind.is_symlink() && root.join(&child).is_file()) {
            let ext = Path::new(&name)
                .extension()
                .map(|e| e.to_string_lossy().to_ascii_lowercase());
            if matches!(ext.as_deref(), Some("glb") | Some("gltf")) {
                out.push(child);
            }
        }
    }
    Ok(())
}

/// A relative path with `/` separators.
fn slash(p: &Path) -> String {
    p.components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect::<Vec<_>>()
        .join("/")
}

/// The absolute, symlink-free form of `p`, which need not exist yet: its
/// deepest existing ancestor is canonicalised and the rest appended.
fn resolve(p: &Path) -> std::io::Result<PathBuf> {
    let abs = if p.is_absolute() {
        p.to_path_buf()
    } else {
        std::env::current_dir()?.join(p)
    };
    let mut base = abs.clone();
    let mut tail: Vec<std::ffi::OsString> = Vec::new();
    while !base.exists() {
        // `file_name` is `None` for a trailing `..`; keep it in the tail,
        // where it cancels the (missing, so not a symlink) name before it.
        let name = match base.components().next_back() {
            Some(Component::Normal(n)) => n.to_owned(),
            Some(Component::ParentDir) => "..".into(),
            Some(Component::CurDir) => ".".into(),
            _ => break,
        };
        match base.parent() {
            Some(parent) => {
                tail.push(name);
                base = parent.to_path_buf();
            }
            None => break,
        }
    }
    let mut out = fs::canonicalize(&base)?;
    for name in tail.into_iter().rev() {
        match Path::new(&name).components().next() {
            Some(Component::ParentDir) => {
                out.pop();
            }
            Some(Component::CurDir) | None => {}
            _ => out.push(name),
        }
    }
    Ok(out)
}

/// 64-bit FNV-1a, as 16 hex digits (stable across Rust versions, unlike
/// `DefaultHasher`).
pub fn fnv1a(bytes: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resolve_handles_missing_tails() {
        let tmp = std::env::temp_dir();
        let r = resolve(&tmp.join("limber_no_such_dir/a/../b")).unwrap();
        assert!(r.ends_with("limber_no_such_dir/b"), "{r:?}");
        let r = resolve(&tmp.join("limber_no_such_dir/x/../y/../b")).unwrap();
        assert!(r.ends_with("limber_no_such_dir/b"), "{r:?}");
        assert!(r.starts_with(fs::canonicalize(&tmp).unwrap()));
    }

    #[test]
    fn parses_batch_rig() {
        use clap::Parser;
        #[derive(Debug, Parser)]
        struct Wrap {
            #[command(flatten)]
            args: Args,
        }
        let p = Wrap::try_parse_from("batch lib -o out --jobs=3 --seed 4".split_whitespace())
            .unwrap()
            .args;
        assert_eq!(p.jobs, 3);
        assert_eq!(p.settings.seed, Some(4));
        assert_eq!(p.in_dir, PathBuf::from("lib"));
        assert!(Wrap::try_parse_from("batch lib -o out --jobs 0".split_whitespace()).is_err());
    }
}
