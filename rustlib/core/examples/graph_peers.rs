//! Driver for tests/test_graph_vs_peers.py and bench/graph_peers.py: reads one
//! JSON request on stdin, runs a `limber_core::graph` / `solve` routine, and
//! prints `{"result": ..., "seconds": ...}` (time of the routine alone).
//!
//! Requests: `{"algo": "dbscan", "dim", "points", "eps", "min_samples"}`,
//! `{"algo": "hdbscan", "dim", "points", "weights"?, "min_cluster_size",
//! "min_samples"?}`, `{"algo": "mst", "points"}` (3-D, total weight),
//! `{"algo": "maxflow", "n", "edges": [[i, j, cap]], "source", "sink"}`,
//! `{"algo": "cholesky", "n", "entries": [[i, j, v]], "rhs"}`.

use std::io::Read;
use std::time::Instant;

use limber_core::graph::{dbscan, hdbscan, mst_points, HdbscanConfig, MaxFlow};
use limber_core::solve::{CooMatrix, SparseCholesky};
use serde_json::{json, Value};

fn num(v: &Value, k: &str) -> Result<f64, String> {
    v[k].as_f64().ok_or_else(|| format!("missing number '{k}'"))
}

fn floats(v: &Value, k: &str) -> Result<Vec<f64>, String> {
    v[k].as_array()
        .ok_or_else(|| format!("missing array '{k}'"))?
        .iter()
        .map(|x| {
            x.as_f64()
                .ok_or_else(|| format!("'{k}' holds a non-number"))
        })
        .collect()
}

fn run(req: &Value) -> Result<Value, String> {
    let e = |x: limber_core::Error| x.to_string();
    let algo = req["algo"].as_str().ok_or("missing 'algo'")?;
    let t = Instant::now();
    let result = match algo {
        "dbscan" => json!(dbscan(
            &floats(req, "points")?,
            num(req, "dim")? as usize,
            num(req, "eps")?,
            num(req, "min_samples")? as usize
        )
        .map_err(e)?),
        "hdbscan" => {
            let weights: Option<Vec<u32>> = match req.get("weights") {
                Some(Value::Array(w)) => {
                    Some(w.iter().map(|x| x.as_u64().unwrap_or(0) as u32).collect())
                }
                _ => None,
            };
            let cfg = HdbscanConfig {
                min_cluster_size: num(req, "min_cluster_size")? as usize,
                min_samples: req["min_samples"].as_u64().map(|x| x as usize),
            };
            json!(hdbscan(
                &floats(req, "points")?,
                num(req, "dim")? as usize,
                weights.as_deref(),
                &cfg
            )
            .map_err(e)?)
        }
        "mst" => {
            let p = floats(req, "points")?;
            let pts: Vec<glam::Vec3> = p
                .chunks_exact(3)
                .map(|c| glam::Vec3::new(c[0] as f32, c[1] as f32, c[2] as f32))
                .collect();
            json!(mst_points(&pts)
                .map_err(e)?
                .iter()
                .map(|x| x.weight)
                .sum::<f64>())
        }
        "maxflow" => {
            let n = num(req, "n")? as usize;
            let (s, k) = (num(req, "source")? as usize, num(req, "sink")? as usize);
            let mut g = MaxFlow::new(n).map_err(e)?;
            for edge in req["edges"].as_array().ok_or("missing 'edges'")? {
                let (i, j, c) = (
                    edge[0].as_u64().unwrap_or(0) as usize,
                    edge[1].as_u64().unwrap_or(0) as usize,
                    edge[2].as_f64().unwrap_or(0.0),
                );
                // Terminal arcs become terminal capacities; the source and sink nodes stay isolated.
                if i == s {
                    g.add_terminal(j, c, 0.0).map_err(e)?;
                } else if j == k {
                    g.add_terminal(i, 0.0, c).map_err(e)?;
                } else if i != k && j != s {
                    g.add_edge(i, j, c, 0.0).map_err(e)?;
                }
            }
            json!(g.solve())
        }
        "cholesky" => {
            let n = num(req, "n")? as usize;
            let mut a = CooMatrix::new(n, n);
            for en in req["entries"].as_array().ok_or("missing 'entries'")? {
                a.push(
                    en[0].as_u64().unwrap_or(0) as usize,
                    en[1].as_u64().unwrap_or(0) as usize,
                    en[2].as_f64().unwrap_or(0.0),
                );
            }
            let f = SparseCholesky::factor(&a.to_csr().map_err(e)?).map_err(e)?;
            json!(f.solve(&floats(req, "rhs")?).map_err(e)?)
        }
        other => return Err(format!("unknown algo '{other}'")),
    };
    Ok(json!({"result": result, "seconds": t.elapsed().as_secs_f64()}))
}

fn main() {
    let mut s = String::new();
    if let Err(err) = std::io::stdin().read_to_string(&mut s) {
        eprintln!("cannot read stdin: {err}");
        std::process::exit(2);
    }
    let out = serde_json::from_str::<Value>(&s)
        .map_err(|e| e.to_string())
        .and_then(|r| run(&r));
    match out {
        Ok(v) => println!("{v}"),
        Err(msg) => {
            eprintln!("{msg}");
            std::process::exit(1);
        }
    }
}
