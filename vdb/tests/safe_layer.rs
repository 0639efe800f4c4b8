//! The safe layer against the real OpenVDB library.

use openvdb_sys::*;

fn ramp(dims: [i32; 3]) -> Vec<f32> {
    // f = 1 + 2i + 3j + 4k at voxel (i, j, k): trilinear sampling is exact.
    let mut v = Vec::new();
    for i in 0..dims[0] {
        for j in 0..dims[1] {
            for k in 0..dims[2] {
                v.push((1 + 2 * i + 3 * j + 4 * k) as f32);
            }
        }
    }
    v
}

fn grid() -> FloatGrid {
    let mut g = FloatGrid::new(0.0).unwrap();
    g.set_name("density").unwrap();
    g.set_grid_class(GridClass::FogVolume).unwrap();
    g.set_transform([0.5, 0.25, 2.0], [1.0, -2.0, 3.0]).unwrap();
    g.copy_from_dense([3, 4, 5], [10, 9, 11], &ramp([10, 9, 11])).unwrap();
    g
}

#[test]
fn dense_copies_round_trip_and_sampling_is_trilinear() {
    assert_eq!(library_version().0, 10);
    let g = grid();
    let mut out = vec![0.0; 10 * 9 * 11];
    g.copy_to_dense([3, 4, 5], [10, 9, 11], &mut out).unwrap();
    assert_eq!(out, ramp([10, 9, 11]));
    assert_eq!(g.active_voxel_count(), 990);
    assert_eq!(g.active_bbox().unwrap(), Some(([3, 4, 5], [12, 12, 15])));
    assert_eq!(g.min_max().unwrap(), (1.0, (1 + 18 + 24 + 40) as f32));
    // Index (3.5, 4.25, 5.75) is relative (0.5, 0.25, 0.75) in the ramp.
    let s = g.sample_index(&[[3.5, 4.25, 5.75], [3.0, 4.0, 5.0]], true).unwrap();
    assert_eq!(s, [1.0 + 1.0 + 0.75 + 3.0, 1.0]);
    // World: voxel (3,4,5) is at (1 + 1.5, -2 + 1, 3 + 10).
    let w = g.index_to_world(&[[3.0, 4.0, 5.0]]).unwrap()[0];
    assert_eq!(w, [2.5, -1.0, 13.0]);
    assert_eq!(g.sample_world(&[w], false).unwrap(), [1.0]);
    assert_eq!(g.world_to_index(&[w]).unwrap()[0], [3.0, 4.0, 5.0]);
    let (m, linear) = g.transform_matrix().unwrap();
    assert!(linear);
    assert_eq!((m[0][0], m[1][1], m[2][2], m[3]), (0.5, 0.25, 2.0, [1.0, -2.0, 3.0, 1.0]));
    let leaves = g.leaves().unwrap();
    let active: usize = leaves.iter().map(|l| (0..LEAF_VOXELS).filter(|&i| l.is_active(i)).count()).sum();
    assert_eq!(active, 990);
}

#[test]
fn files_metadata_compression_and_errors() {
    let d = tempfile::tempdir().unwrap();
    let mut g = grid();
    g.metadata_mut().insert("amr_level", 2i32).unwrap();
    g.metadata_mut().insert("amr_cells", 1i64 << 40).unwrap();
    let mut meta = MetaMap::new().unwrap();
    meta.insert("s", "text with ünïcode").unwrap();
    meta.insert("b", true).unwrap();
    meta.insert("d", 0.1f64).unwrap();
    meta.insert("v", [1.5, -2.0, 1e300]).unwrap();
    meta.insert("i", [1, -2, 3]).unwrap();
    for c in [Compression::None, Compression::Zip, Compression::Blosc] {
        let p = d.path().join(format!("{c:?}.vdb"));
        write_grids(&p, &[&g], &meta, c).unwrap();
        let mut f = VdbFile::open(&p, true).unwrap();
        assert_eq!(f.grid_names(), ["density"]);
        assert_eq!(f.grid_type("density").unwrap(), "Tree_float_5_4_3");
        let m = f.metadata().unwrap();
        assert_eq!(m.get("s").unwrap(), Some(MetaValue::String("text with ünïcode".into())));
        assert_eq!(m.get("b").unwrap(), Some(MetaValue::Bool(true)));
        assert_eq!(m.get("d").unwrap(), Some(MetaValue::Double(0.1)));
        assert_eq!(m.get("v").unwrap(), Some(MetaValue::Vec3d([1.5, -2.0, 1e300])));
        assert_eq!(m.get("i").unwrap(), Some(MetaValue::Vec3i([1, -2, 3])));
        assert_eq!(m.get("missing").unwrap(), None);
        let head = f.read_grid_metadata("density").unwrap();
        assert_eq!(head.metadata().get("amr_level").unwrap(), Some(MetaValue::Int32(2)));
        assert_eq!(head.metadata().get("amr_cells").unwrap().unwrap().as_i64(), Some(1 << 40));
        assert_eq!(head.grid_class(), GridClass::FogVolume);
        let back = f.read_grid("density").unwrap();
        let mut out = vec![0.0; 990];
        back.copy_to_dense([3, 4, 5], [10, 9, 11], &mut out).unwrap();
        assert_eq!(out, ramp([10, 9, 11]), "{c:?}");
        // OpenVDB's own message comes through, with what we were doing.
        let e = f.read_grid("nope").unwrap_err();
        assert!(e.to_string().contains("read grid \"nope\"") && e.message.contains("nope"), "{e}");
    }
    let e = VdbFile::open(d.path().join("absent.vdb"), true).err().unwrap();
    assert!(e.to_string().contains("absent.vdb"), "{e}");
    std::fs::write(d.path().join("junk.vdb"), b"junk junk junk junk").unwrap();
    assert!(VdbFile::open(d.path().join("junk.vdb"), true).is_err());
}

#[test]
fn bad_arguments_are_errors_not_crashes() {
    let mut g = FloatGrid::new(0.0).unwrap();
    // OpenVDB refuses voxel volumes below ~3e-15.
    let e = g.set_transform([1e-6; 3], [0.0; 3]).unwrap_err();
    assert!(e.message.contains("singular") || e.message.contains("Non-zero scale"), "{e}");
    assert!(g.copy_from_dense([0; 3], [2, 2, 2], &[0.0; 7]).is_err());
    assert!(g.copy_from_dense([0; 3], [0, 2, 2], &[]).is_err());
    let e = write_grids("/proc/no/such/dir/x.vdb", &[&g], &MetaMap::new().unwrap(), Compression::Zip).unwrap_err();
    assert!(e.to_string().contains("/proc/no/such/dir/x.vdb"), "{e}");
}
