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
//!   (relative to `OUT_DIR`), the error message of a failure, warnings and
//!   seconds. A re-run skips assets that are `done` with the same input size,
//!   mtime and settings and whose output still exists; everything else
//!   (failed, new, changed) is rigged again;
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
    #[serde(default)]
    error: Option<String>,
    #[serde(default)]
    warnings: Vec<String>,
    #[serde(default)]
    seconds: f64,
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

    fs::create_dir_all(&args.out_dir).map_err(|e| Error::io(&args.out_dir, e))?;
    let out_dir = fs::canonicalize(&args.out_dir).map_err(|e| Error::io(&args.out_dir, e))?;
    let manifest_path = out_dir.join(MANIFEST);
    let manifest = if manifest_path.exists() {
        let m: Manifest = limber_core::io::read_json(&manifest_path)?;
        if m.format != FORMAT {
            return Err(Error::format(format!(
                "{}: not a batch rig manifest; remove it or pick another OUT_DIR",
                manifest_path.display()
            ))
            .into());
        }
        m
    } else {
        Manifest::empty()
    };

    // Decide what to do; outputs that collide (a.glb and a.gltf) or would
    // land inside IN_DIR fail up front.
    let mut todo: Vec<Asset> = Vec::new();
    let mut up_front: Vec<(Asset, String)> = Vec::new();
    let mut skipped = 0usize;
    let mut claimed: BTreeMap<String, String> = BTreeMap::new();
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
        let unchanged = match (manifest.assets.get(&key), stamp(&asset.input)) {
            (Some(e), Ok(now)) => {
                e.status == Status::Done
                    && e.input == now
                    && e.config_hash == config_hash
                    && out_dir.join(&output_rel).is_file()
            }
            _ => false,
        };
        if unchanged {
            skipped += 1;
        } else {
            todo.push(asset);
        }
    }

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
    let result = (|| -> Result<Vec<String>, Error> {
        if let Err(e) = &before {
            return Err(e.clone());
        }
        if let Some(parent) = output.parent() {
            fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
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
    match result {
        Ok(warnings) => Entry {
            status: Status::Done,
            input,
            config_hash: config_hash.to_owned(),
            output: Some(asset.output_rel.clone()),
            report: Some(asset.report_rel.clone()),
            error: None,
            warnings,
            seconds,
        },
        Err(e) => {
            // Outputs of an earlier version of this asset are stale now.
            let _ = fs::remove_file(&output);
            let _ = fs::remove_file(&report);
            Entry {
                status: Status::Failed,
                input,
                config_hash: config_hash.to_owned(),
                output: None,
                report: None,
                error: Some(e.to_string()),
                warnings: Vec::new(),
                seconds,
            }
        }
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
fn fnv1a(bytes: &[u8]) -> String {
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
