/*
 * avdb.h -- the small C interface amrcast uses to reach OpenVDB 10.
 *
 * Every function catches every C++ exception: a failing call returns a
 * non-zero status (or NULL) and leaves OpenVDB's message in a thread-local
 * buffer read with avdb_last_error(). Nothing thrown ever crosses into Rust.
 *
 * Only FloatGrid is exposed: amrcast stores one float grid per (field, level).
 * Calls are batched (dense boxes, whole leaves, arrays of sample points)
 * because one FFI round trip per voxel would cost more than the work.
 */
#ifndef AVDB_H
#define AVDB_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

typedef struct avdb_grid avdb_grid;       /* an owned openvdb::FloatGrid::Ptr */
typedef struct avdb_metamap avdb_metamap; /* an owned openvdb::MetaMap */
typedef struct avdb_file avdb_file;       /* an open openvdb::io::File for reading */

/* Status codes. */
enum { AVDB_OK = 0, AVDB_ERROR = 1, AVDB_NOT_FOUND = 2, AVDB_WRONG_TYPE = 3 };

/* Metadata value kinds, as reported by avdb_meta_kind(). */
enum {
    AVDB_META_NONE = 0,
    AVDB_META_STRING = 1,
    AVDB_META_BOOL = 2,
    AVDB_META_INT32 = 3,
    AVDB_META_INT64 = 4,
    AVDB_META_FLOAT = 5,
    AVDB_META_DOUBLE = 6,
    AVDB_META_VEC3I = 7,
    AVDB_META_VEC3D = 8,
    AVDB_META_OTHER = 9
};

/* Compression flags, the values of openvdb::io::COMPRESS_*; OR them. */
enum { AVDB_COMPRESS_NONE = 0, AVDB_COMPRESS_ZIP = 1, AVDB_COMPRESS_ACTIVE_MASK = 2, AVDB_COMPRESS_BLOSC = 4 };

/* Grid classes (openvdb::GridClass). */
enum { AVDB_CLASS_UNKNOWN = 0, AVDB_CLASS_LEVEL_SET = 1, AVDB_CLASS_FOG_VOLUME = 2, AVDB_CLASS_STAGGERED = 3 };

/* The message of the last failed call on this thread ("" if none). */
const char *avdb_last_error(void);

/* openvdb::initialize(); idempotent and thread-safe. */
int avdb_initialize(void);
/* Library version as major*10000 + minor*100 + patch. */
int avdb_library_version(void);

/* Strings returned by the shim are malloc'd; free them with this. */
void avdb_string_free(char *s);

/* ---- grids ---------------------------------------------------------- */
avdb_grid *avdb_grid_new(float background);
void avdb_grid_free(avdb_grid *g);
int avdb_grid_set_name(avdb_grid *g, const char *name);
char *avdb_grid_name(const avdb_grid *g);
int avdb_grid_set_class(avdb_grid *g, int grid_class);
int avdb_grid_class(const avdb_grid *g);
float avdb_grid_background(const avdb_grid *g);

/* A linear transform: world = index * scale + translation (per axis). */
int avdb_grid_set_transform(avdb_grid *g, const double scale[3], const double translation[3]);
/* The transform's 4x4 matrix, row-vector convention (OpenVDB's): world = [i j k 1] * M. */
int avdb_grid_transform_matrix(const avdb_grid *g, double m[16], int *is_linear);
int avdb_grid_voxel_size(const avdb_grid *g, double out[3]);
/* Bulk index<->world conversion of n points (3n doubles, in place allowed). */
int avdb_grid_index_to_world(const avdb_grid *g, const double *in, double *out, size_t n);
int avdb_grid_world_to_index(const avdb_grid *g, const double *in, double *out, size_t n);

/* Dense copies. The box is [min, min+dims) in index space; data is C order
 * with x slowest and z fastest (OpenVDB's LayoutZYX).
 * copy_from_dense writes every voxel of the box and marks all of them active. */
int avdb_grid_copy_from_dense(avdb_grid *g, const int32_t min[3], const int32_t dims[3], const float *data);
int avdb_grid_copy_to_dense(const avdb_grid *g, const int32_t min[3], const int32_t dims[3], float *out);

/* Active topology. Returns 1 in *empty when nothing is active. max is inclusive. */
int avdb_grid_active_bbox(const avdb_grid *g, int32_t min[3], int32_t max[3], int *empty);
uint64_t avdb_grid_active_voxel_count(const avdb_grid *g);
uint64_t avdb_grid_memory_usage(const avdb_grid *g);
/* Minimum and maximum over active values. */
int avdb_grid_eval_min_max(const avdb_grid *g, float *min, float *max);

/* Leaves: count, then copy origins (3 ints each), values (512 each) and
 * value masks (8 x uint64 each) of all leaves, in tree order. Any pointer may be NULL. */
uint64_t avdb_grid_leaf_count(const avdb_grid *g);
int avdb_grid_copy_leaves(const avdb_grid *g, uint64_t capacity, int32_t *origins, float *values, uint64_t *masks);

/* Bulk sampling of n points (3n doubles) given in index space (space = 0)
 * or world space (space = 1); order 0 = nearest voxel, 1 = trilinear. */
int avdb_grid_sample(const avdb_grid *g, const double *xyz, size_t n, int space, int order, float *out);

/* The grid's own metadata map (borrowed; valid while the grid lives). */
avdb_metamap *avdb_grid_metadata(avdb_grid *g);
const avdb_metamap *avdb_grid_metadata_const(const avdb_grid *g);

/* ---- metadata --------------------------------------------------------- */
avdb_metamap *avdb_metamap_new(void);
void avdb_metamap_free(avdb_metamap *m);
size_t avdb_meta_count(const avdb_metamap *m);
/* Key of the i-th entry (malloc'd), NULL when out of range. */
char *avdb_meta_key(const avdb_metamap *m, size_t i);
int avdb_meta_kind(const avdb_metamap *m, const char *key);
/* The OpenVDB type name of an entry ("string", "vec3d", ...), malloc'd. */
char *avdb_meta_type_name(const avdb_metamap *m, const char *key);
int avdb_meta_remove(avdb_metamap *m, const char *key);

int avdb_meta_set_string(avdb_metamap *m, const char *key, const char *value, size_t len);
int avdb_meta_set_bool(avdb_metamap *m, const char *key, int value);
int avdb_meta_set_int32(avdb_metamap *m, const char *key, int32_t value);
int avdb_meta_set_int64(avdb_metamap *m, const char *key, int64_t value);
int avdb_meta_set_float(avdb_metamap *m, const char *key, float value);
int avdb_meta_set_double(avdb_metamap *m, const char *key, double value);
int avdb_meta_set_vec3i(avdb_metamap *m, const char *key, const int32_t value[3]);
int avdb_meta_set_vec3d(avdb_metamap *m, const char *key, const double value[3]);

/* Getters return AVDB_NOT_FOUND or AVDB_WRONG_TYPE when appropriate. */
int avdb_meta_get_string(const avdb_metamap *m, const char *key, char **value, size_t *len);
int avdb_meta_get_bool(const avdb_metamap *m, const char *key, int *value);
int avdb_meta_get_int32(const avdb_metamap *m, const char *key, int32_t *value);
int avdb_meta_get_int64(const avdb_metamap *m, const char *key, int64_t *value);
int avdb_meta_get_float(const avdb_metamap *m, const char *key, float *value);
int avdb_meta_get_double(const avdb_metamap *m, const char *key, double *value);
int avdb_meta_get_vec3i(const avdb_metamap *m, const char *key, int32_t value[3]);
int avdb_meta_get_vec3d(const avdb_metamap *m, const char *key, double value[3]);

/* ---- files ------------------------------------------------------------ */
/* Write grids with file-level metadata (may be NULL) and compression flags. */
int avdb_write(const char *path, avdb_grid *const *grids, size_t n, const avdb_metamap *file_meta, uint32_t compression);

/* Open for reading. With delayed_load, leaf buffers are read on first touch. */
avdb_file *avdb_file_open(const char *path, int delayed_load);
void avdb_file_close(avdb_file *f);
/* The file's library version string, e.g. "10.0/224" (malloc'd). */
char *avdb_file_version(const avdb_file *f);
size_t avdb_file_grid_count(const avdb_file *f);
/* Name of the i-th grid (malloc'd), NULL when out of range. */
char *avdb_file_grid_name(const avdb_file *f, size_t i);
/* Type name of the named grid ("Tree_float_5_4_3", ...), malloc'd. */
char *avdb_file_grid_type(const avdb_file *f, const char *name);
/* A copy of the file-level metadata. */
avdb_metamap *avdb_file_metadata(const avdb_file *f);
/* Grid with its metadata and transform but no voxels (cheap). */
avdb_grid *avdb_file_read_grid_metadata(const avdb_file *f, const char *name);
/* The whole grid; fails with AVDB_WRONG_TYPE (NULL + message) if not a FloatGrid. */
avdb_grid *avdb_file_read_grid(avdb_file *f, const char *name);

#ifdef __cplusplus
}
#endif
#endif /* AVDB_H */
