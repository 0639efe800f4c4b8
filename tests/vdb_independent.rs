//! Our .vdb files as independent readers see them: pyopenvdb (Debian's
//! python3-openvdb, /usr/bin/python3) and OpenVDB's `vdb_print`.

mod common;

use std::process::Command;

use amrcast::amr::{synthetic, Selection};
use amrcast::vdbio::{write_vdb, WriteOptions};
use common::*;
use serde_json::Value;

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

#[test]
fn pyopenvdb_sees_grids_transforms_metadata_and_values() {
    for name in ["gauss:12", "deep", "gauss4:8"] {
        let mut h = synthetic::generate(name, &Selection::all()).unwrap();
        if name == "gauss:12" {
            h.fields[1].levels[1][0][5] = f32::NAN; // NaN must survive too
        }
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("x.vdb");
        let rep = write_vdb(&h, &p, &WriteOptions::default()).unwrap();
        let j: Value =
            serde_json::from_str(&oracle("/usr/bin/python3", "inspect_vdb.py", &[p.to_str().unwrap(), "--values"]))
                .unwrap();
        assert_eq!(j["library"][0], 10, "pyopenvdb is OpenVDB 10");
        let fm = &j["file_metadata"];
        assert_eq!(fm["amr_levels"], h.levels.len());
        assert_eq!(fm["amr_source"], h.source.as_str());
        assert_eq!(f64s(&fm["amr_domain_left"]), h.domain_left);
        assert_eq!(fm["amr_world_scale"].as_f64().unwrap(), rep.layout.world.scale);
        let grids = j["grids"].as_array().unwrap();
        assert_eq!(grids.len(), h.fields.len() * h.levels.len());
        let scale = rep.layout.world.scale;
        for f in &h.fields {
            for (l, level) in h.levels.iter().enumerate() {
                let gname = if l == 0 { f.info.name.clone() } else { format!("{}_level{l}", f.info.name) };
                let g =
                    grids.iter().find(|g| g["name"] == gname.as_str()).unwrap_or_else(|| panic!("{name}: no {gname}"));
                assert_eq!(g["value_type"], "float");
                assert_eq!(g["class"], "fog volume");
                assert_eq!(g["metadata"]["amr_level"], l);
                assert_eq!(g["metadata"]["amr_field"], f.info.name.as_str());
                let hl = h.cell_size(l);
                // Exact up to OpenVDB's own double arithmetic (1 ulp seen for 1/12).
                let vs = f64s(&g["voxel_size"]);
                for a in 0..3 {
                    let want = hl[a] * scale;
                    assert!((vs[a] - want).abs() <= 4.0 * f64::EPSILON * want, "{name} {gname}: {vs:?}");
                }
                // Voxel (0,0,0) is the centre of AMR cell (0,0,0) of this level.
                let v0 = f64s(&g["voxel0_world"]);
                for a in 0..3 {
                    let want = (h.domain_left[a] + 0.5 * hl[a] - rep.layout.world.offset[a]) * scale;
                    assert!((v0[a] - want).abs() <= 1e-12 * want.abs().max(1.0), "{gname} origin {v0:?}");
                }
                // The active voxels are exactly the boxes.
                let cells: u64 = level.boxes.iter().map(|b| b.cells()).sum();
                assert_eq!(g["active_voxels"].as_u64().unwrap(), cells, "{gname}");
                let lo = [0, 1, 2].map(|a| level.boxes.iter().map(|b| b.lo[a]).min().unwrap());
                let hi = [0, 1, 2].map(|a| level.boxes.iter().map(|b| b.hi()[a] - 1).max().unwrap());
                let bb = &g["active_bbox"];
                assert_eq!(f64s(&bb[0]), lo.map(|v| v as f64), "{gname}");
                assert_eq!(f64s(&bb[1]), hi.map(|v| v as f64), "{gname}");
                // Every value, bit for bit, through copyToArray.
                for (b, values) in f.levels[l].iter().enumerate() {
                    let bits: Vec<u32> =
                        g["box_bits"][b].as_array().unwrap().iter().map(|x| x.as_u64().unwrap() as u32).collect();
                    let ours: Vec<u32> = values.iter().map(|v| v.to_bits()).collect();
                    assert!(bits == ours, "{name} {gname} box {b}: values differ");
                }
            }
        }
    }
}

#[test]
fn vdb_print_lists_the_grids() {
    let h = synthetic::generate("gauss:8", &Selection::all()).unwrap();
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("x.vdb");
    write_vdb(&h, &p, &WriteOptions::default()).unwrap();
    let out = Command::new("vdb_print")
        .args(["-l", "-m"])
        .arg(&p)
        .output()
        .expect("vdb_print (libopenvdb-tools) is missing: run tools/test");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for g in [
        "Name: density\n",
        "Name: density_level1",
        "Name: temperature_level2",
        "amrcast_hierarchy:",
        "class: fog volume",
    ] {
        assert!(text.contains(g), "vdb_print output lacks {g:?}");
    }
    assert!(text.contains("voxel size: 0.0625"), "level-1 voxel size 1/16");
}
