#![allow(dead_code)] // each user takes what it needs
//! A minimal GDF writer for the fuzz target and tests/faults.rs (shared by
//! `#[path]`): writes exactly the datasets and attributes a [`GdfSpec`]
//! lists, right or wrong, so readers can be fed files that lie.

use std::path::Path;

use hdf5::types::VarLenUnicode;

/// A dataset: shape and row-major values (`values.len()` = product of shape).
#[derive(Debug, Clone)]
pub struct Table<T> {
    pub shape: Vec<usize>,
    pub values: Vec<T>,
}

impl<T> Table<T> {
    /// An N x `cols` table from rows.
    pub fn rows<const C: usize>(rows: &[[T; C]]) -> Table<T>
    where
        T: Copy,
    {
        Table { shape: vec![rows.len(), C], values: rows.iter().flatten().copied().collect() }
    }
}

#[derive(Debug, Clone)]
pub struct GdfSpec {
    pub refine_by: Vec<f64>,
    pub domain_dimensions: Vec<i64>,
    pub domain_left_edge: Vec<f64>,
    pub domain_right_edge: Vec<f64>,
    /// Further integer attributes of /simulation_parameters
    /// (dimensionality, num_ghost_zones, geometry, field_ordering).
    pub int_attrs: Vec<(String, i64)>,
    pub grid_dimensions: Table<i32>,
    pub grid_left_index: Table<i64>,
    pub grid_level: Table<i32>,
    /// `/field_types/<name>` with an optional `field_units` attribute.
    pub field_types: Option<Vec<(String, Option<String>)>>,
    /// `/data/grid_%010d/<field>` datasets: (grid, field, data).
    pub data: Vec<(usize, String, Table<f64>)>,
    /// `/dataset_units/length_unit` value and `unit` attribute.
    pub length_unit: Option<(f64, Option<String>)>,
}

impl GdfSpec {
    /// One grid of `dims` cells on level 0 covering the unit cube, field
    /// "density" filled with 1.
    pub fn one_grid(dims: [i32; 3]) -> GdfSpec {
        let n = dims.iter().map(|&d| d as usize).product();
        GdfSpec {
            refine_by: vec![2.0],
            domain_dimensions: dims.iter().map(|&d| d as i64).collect(),
            domain_left_edge: vec![0.0; 3],
            domain_right_edge: vec![1.0; 3],
            int_attrs: vec![("dimensionality".into(), 3), ("num_ghost_zones".into(), 0)],
            grid_dimensions: Table::rows(&[dims]),
            grid_left_index: Table::rows(&[[0i64; 3]]),
            grid_level: Table { shape: vec![1], values: vec![0] },
            field_types: Some(vec![("density".into(), Some("g/cm**3".into()))]),
            data: vec![(
                0,
                "density".into(),
                Table { shape: dims.iter().map(|&d| d as usize).collect(), values: vec![1.0; n] },
            )],
            length_unit: Some((1.0, Some("cm".into()))),
        }
    }

    pub fn write(&self, path: &Path) -> hdf5::Result<()> {
        let f = hdf5::File::create(path)?;
        let sp = f.create_group("simulation_parameters")?;
        let attr_f64 = |loc: &hdf5::Group, name: &str, v: &[f64]| -> hdf5::Result<()> {
            loc.new_attr::<f64>().shape(v.len()).create(name)?.write_raw(v)
        };
        let attr_i64 = |loc: &hdf5::Group, name: &str, v: &[i64]| -> hdf5::Result<()> {
            loc.new_attr::<i64>().shape(v.len()).create(name)?.write_raw(v)
        };
        attr_f64(&sp, "refine_by", &self.refine_by)?;
        attr_i64(&sp, "domain_dimensions", &self.domain_dimensions)?;
        attr_f64(&sp, "domain_left_edge", &self.domain_left_edge)?;
        attr_f64(&sp, "domain_right_edge", &self.domain_right_edge)?;
        for (k, v) in &self.int_attrs {
            if !sp.attr_names()?.contains(k) {
                attr_i64(&sp, k, &[*v])?;
            }
        }
        f.new_dataset::<i32>()
            .shape(self.grid_dimensions.shape.clone())
            .create("grid_dimensions")?
            .write_raw(&self.grid_dimensions.values)?;
        f.new_dataset::<i64>()
            .shape(self.grid_left_index.shape.clone())
            .create("grid_left_index")?
            .write_raw(&self.grid_left_index.values)?;
        f.new_dataset::<i32>()
            .shape(self.grid_level.shape.clone())
            .create("grid_level")?
            .write_raw(&self.grid_level.values)?;
        if let Some(ft) = &self.field_types {
            let g = f.create_group("field_types")?;
            for (name, units) in ft {
                if g.link_exists(name) {
                    continue;
                }
                let fg = g.create_group(name)?;
                if let Some(u) = units {
                    let s: VarLenUnicode = u.parse().map_err(|e| hdf5::Error::from(format!("{e}")))?;
                    fg.new_attr::<VarLenUnicode>().create("field_units")?.write_scalar(&s)?;
                }
            }
        }
        let data = f.create_group("data")?;
        for (gi, field, t) in &self.data {
            let gname = format!("grid_{gi:010}");
            let g = if data.link_exists(&gname) { data.group(&gname)? } else { data.create_group(&gname)? };
            if g.link_exists(field) {
                continue;
            }
            g.new_dataset::<f64>().shape(t.shape.clone()).create(field.as_str())?.write_raw(&t.values)?;
        }
        if let Some((v, unit)) = &self.length_unit {
            let du = f.create_group("dataset_units")?;
            let ds = du.new_dataset::<f64>().shape(1).create("length_unit")?;
            ds.write_raw(&[*v])?;
            if let Some(u) = unit {
                let s: VarLenUnicode = u.parse().map_err(|e| hdf5::Error::from(format!("{e}")))?;
                ds.new_attr::<VarLenUnicode>().create("unit")?.write_scalar(&s)?;
            }
        }
        Ok(())
    }
}
