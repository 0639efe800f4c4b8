// avdb.cpp -- the C++ side of avdb.h. One translation unit on purpose:
// OpenVDB headers are heavy and builds run on two cores.
//
// Every entry point runs its body inside guard(), which converts any C++
// exception into a status code plus a thread-local message.

#include "avdb.h"

#include <openvdb/openvdb.h>
#include <openvdb/io/File.h>
#include <openvdb/tools/Dense.h>
#include <openvdb/tools/Interpolation.h>

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <cmath>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

struct avdb_grid {
    openvdb::GridBase::Ptr base;
    openvdb::FloatGrid::Ptr flt; // null when the grid is not a FloatGrid
};

// avdb_metamap is never defined: the handle is an openvdb::MetaMap*, either
// owned (avdb_metamap_new) or borrowed from a grid (a GridBase is a MetaMap).

struct avdb_file {
    std::unique_ptr<openvdb::io::File> file;
};

namespace {

thread_local std::string g_last_error;

void set_error(const std::string &msg) { g_last_error = msg; }

openvdb::MetaMap *meta_of(avdb_metamap *m) { return reinterpret_cast<openvdb::MetaMap *>(m); }
const openvdb::MetaMap *meta_of(const avdb_metamap *m) { return reinterpret_cast<const openvdb::MetaMap *>(m); }
avdb_metamap *handle_of(openvdb::MetaMap *m) { return reinterpret_cast<avdb_metamap *>(m); }

// Runs f(); returns AVDB_OK, or AVDB_ERROR with the exception's message kept.
template <typename F> int guard(F &&f) {
    try {
        g_last_error.clear();
        return f();
    } catch (const openvdb::Exception &e) {
        set_error(e.what());
    } catch (const std::exception &e) {
        set_error(e.what());
    } catch (...) {
        set_error("unknown C++ exception");
    }
    return AVDB_ERROR;
}

// Like guard() for functions returning a pointer: NULL on failure.
template <typename T, typename F> T *guard_ptr(F &&f) {
    T *out = nullptr;
    int rc = guard([&]() {
        out = f();
        return AVDB_OK;
    });
    return rc == AVDB_OK ? out : nullptr;
}

char *dup_string(const std::string &s) {
    char *p = static_cast<char *>(std::malloc(s.size() + 1));
    if (!p) throw std::bad_alloc();
    std::memcpy(p, s.data(), s.size());
    p[s.size()] = '\0';
    return p;
}

openvdb::FloatGrid &float_grid(const avdb_grid *g) {
    if (!g) throw std::invalid_argument("null grid handle");
    if (!g->flt) throw openvdb::TypeError("grid '" + g->base->getName() + "' is not a FloatGrid but " + g->base->type());
    return *g->flt;
}

openvdb::CoordBBox box_of(const int32_t min[3], const int32_t dims[3]) {
    for (int a = 0; a < 3; ++a)
        if (dims[a] <= 0) throw openvdb::ValueError("dense box has a non-positive dimension");
    openvdb::Coord lo(min[0], min[1], min[2]);
    openvdb::Coord hi(min[0] + dims[0] - 1, min[1] + dims[1] - 1, min[2] + dims[2] - 1);
    return openvdb::CoordBBox(lo, hi);
}

template <typename T> const openvdb::TypedMetadata<T> *typed(const avdb_metamap *m, const char *key, int *rc) {
    openvdb::Metadata::ConstPtr meta = (*meta_of(m))[key];
    if (!meta) {
        *rc = AVDB_NOT_FOUND;
        set_error(std::string("no metadata entry '") + key + "'");
        return nullptr;
    }
    auto *t = dynamic_cast<const openvdb::TypedMetadata<T> *>(meta.get());
    if (!t) {
        *rc = AVDB_WRONG_TYPE;
        set_error(std::string("metadata entry '") + key + "' has type " + meta->typeName());
        return nullptr;
    }
    *rc = AVDB_OK;
    return t;
}

template <typename T> int get_meta(const avdb_metamap *m, const char *key, T *out) {
    return guard([&]() {
        int rc;
        auto *t = typed<T>(m, key, &rc);
        if (t) *out = t->value();
        return rc;
    });
}

template <typename T> int set_meta(avdb_metamap *m, const char *key, const T &v) {
    return guard([&]() {
        meta_of(m)->removeMeta(key);
        meta_of(m)->insertMeta(key, openvdb::TypedMetadata<T>(v));
        return AVDB_OK;
    });
}

} // namespace

extern "C" {

const char *avdb_last_error(void) { return g_last_error.c_str(); }

int avdb_initialize(void) {
    return guard([]() {
        openvdb::initialize();
        return AVDB_OK;
    });
}

int avdb_library_version(void) {
    return OPENVDB_LIBRARY_MAJOR_VERSION_NUMBER * 10000 + OPENVDB_LIBRARY_MINOR_VERSION_NUMBER * 100 +
           OPENVDB_LIBRARY_PATCH_VERSION_NUMBER;
}

void avdb_string_free(char *s) { std::free(s); }

// ---- grids ---------------------------------------------------------------

avdb_grid *avdb_grid_new(float background) {
    return guard_ptr<avdb_grid>([&]() {
        auto g = openvdb::FloatGrid::create(background);
        return new avdb_grid{g, g};
    });
}

void avdb_grid_free(avdb_grid *g) { delete g; }

int avdb_grid_set_name(avdb_grid *g, const char *name) {
    return guard([&]() {
        g->base->setName(name);
        return AVDB_OK;
    });
}

char *avdb_grid_name(const avdb_grid *g) {
    return guard_ptr<char>([&]() { return dup_string(g->base->getName()); });
}

int avdb_grid_set_class(avdb_grid *g, int grid_class) {
    return guard([&]() {
        g->base->setGridClass(static_cast<openvdb::GridClass>(grid_class));
        return AVDB_OK;
    });
}

int avdb_grid_class(const avdb_grid *g) { return static_cast<int>(g->base->getGridClass()); }

float avdb_grid_background(const avdb_grid *g) { return g->flt ? g->flt->background() : 0.0f; }

int avdb_grid_set_transform(avdb_grid *g, const double scale[3], const double translation[3]) {
    return guard([&]() {
        openvdb::math::Mat4d m = openvdb::math::Mat4d::identity();
        m.preScale(openvdb::Vec3d(scale[0], scale[1], scale[2]));
        m.postTranslate(openvdb::Vec3d(translation[0], translation[1], translation[2]));
        g->base->setTransform(openvdb::math::Transform::createLinearTransform(m));
        return AVDB_OK;
    });
}

int avdb_grid_transform_matrix(const avdb_grid *g, double out[16], int *is_linear) {
    return guard([&]() {
        const openvdb::math::Transform &t = g->base->constTransform();
        *is_linear = t.isLinear() ? 1 : 0;
        openvdb::math::Mat4d m = t.baseMap()->getAffineMap()->getMat4();
        for (int r = 0; r < 4; ++r)
            for (int c = 0; c < 4; ++c) out[r * 4 + c] = m(r, c);
        return AVDB_OK;
    });
}

int avdb_grid_voxel_size(const avdb_grid *g, double out[3]) {
    return guard([&]() {
        openvdb::Vec3d v = g->base->voxelSize();
        for (int a = 0; a < 3; ++a) out[a] = v[a];
        return AVDB_OK;
    });
}

int avdb_grid_index_to_world(const avdb_grid *g, const double *in, double *out, size_t n) {
    return guard([&]() {
        const openvdb::math::Transform &t = g->base->constTransform();
        for (size_t i = 0; i < n; ++i) {
            openvdb::Vec3d w = t.indexToWorld(openvdb::Vec3d(in[3 * i], in[3 * i + 1], in[3 * i + 2]));
            out[3 * i] = w[0], out[3 * i + 1] = w[1], out[3 * i + 2] = w[2];
        }
        return AVDB_OK;
    });
}

int avdb_grid_world_to_index(const avdb_grid *g, const double *in, double *out, size_t n) {
    return guard([&]() {
        const openvdb::math::Transform &t = g->base->constTransform();
        for (size_t i = 0; i < n; ++i) {
            openvdb::Vec3d x = t.worldToIndex(openvdb::Vec3d(in[3 * i], in[3 * i + 1], in[3 * i + 2]));
            out[3 * i] = x[0], out[3 * i + 1] = x[1], out[3 * i + 2] = x[2];
        }
        return AVDB_OK;
    });
}

int avdb_grid_copy_from_dense(avdb_grid *g, const int32_t min[3], const int32_t dims[3], const float *data) {
    return guard([&]() {
        openvdb::FloatGrid &grid = float_grid(g);
        openvdb::CoordBBox bbox = box_of(min, dims);
        // Dense<> wants a mutable pointer but copyFromDense only reads it.
        openvdb::tools::Dense<float, openvdb::tools::LayoutZYX> dense(bbox, const_cast<float *>(data));
        openvdb::tools::copyFromDense(dense, grid, /*tolerance=*/0.0f, /*serial=*/false);
        // copyFromDense leaves voxels equal to the background inactive, and
        // treats NaN as "equal to the background" and drops it. An AMR box
        // is data everywhere and NaN is data (reported, handled by the
        // renderer), so both are put back voxel by voxel. (A MaskTree union
        // per box would walk a whole 32^3 node table for every box: most of
        // a 10^5-box conversion.)
        const float background = grid.background();
        const size_t n = size_t(dims[0]) * dims[1] * dims[2];
        openvdb::FloatGrid::Accessor acc = grid.getAccessor();
        for (size_t i = 0; i < n; ++i) {
            const float v = data[i];
            const bool nan = std::isnan(v);
            if (nan || v == background) {
                const size_t x = i / (size_t(dims[1]) * dims[2]), r = i % (size_t(dims[1]) * dims[2]);
                const openvdb::Coord c(min[0] + int32_t(x), min[1] + int32_t(r / dims[2]), min[2] + int32_t(r % dims[2]));
                if (nan) {
                    acc.setValue(c, v);
                } else {
                    acc.setValueOn(c);
                }
            }
        }
        return AVDB_OK;
    });
}

int avdb_grid_copy_to_dense(const avdb_grid *g, const int32_t min[3], const int32_t dims[3], float *out) {
    return guard([&]() {
        const openvdb::FloatGrid &grid = float_grid(g);
        openvdb::CoordBBox bbox = box_of(min, dims);
        openvdb::tools::Dense<float, openvdb::tools::LayoutZYX> dense(bbox, out);
        openvdb::tools::copyToDense(grid, dense, /*serial=*/false);
        return AVDB_OK;
    });
}

int avdb_grid_active_bbox(const avdb_grid *g, int32_t min[3], int32_t max[3], int *empty) {
    return guard([&]() {
        openvdb::CoordBBox b = g->base->evalActiveVoxelBoundingBox();
        *empty = b.empty() ? 1 : 0;
        for (int a = 0; a < 3; ++a) min[a] = b.min()[a], max[a] = b.max()[a];
        return AVDB_OK;
    });
}

uint64_t avdb_grid_active_voxel_count(const avdb_grid *g) { return g->base->activeVoxelCount(); }

uint64_t avdb_grid_memory_usage(const avdb_grid *g) { return g->base->memUsage(); }

int avdb_grid_eval_min_max(const avdb_grid *g, float *min, float *max) {
    return guard([&]() {
        const openvdb::FloatGrid &grid = float_grid(g);
        openvdb::math::MinMax<float> mm = openvdb::tools::minMax(grid.tree());
        *min = mm.min();
        *max = mm.max();
        return AVDB_OK;
    });
}

uint64_t avdb_grid_leaf_count(const avdb_grid *g) { return g->flt ? g->flt->tree().leafCount() : 0; }

int avdb_grid_copy_leaves(const avdb_grid *g, uint64_t capacity, int32_t *origins, float *values, uint64_t *masks) {
    return guard([&]() {
        const openvdb::FloatGrid &grid = float_grid(g);
        using Leaf = openvdb::FloatTree::LeafNodeType;
        uint64_t i = 0;
        for (auto it = grid.tree().cbeginLeaf(); it; ++it, ++i) {
            if (i >= capacity) throw openvdb::IndexError("leaf buffer too small");
            const Leaf &leaf = *it;
            if (origins) {
                openvdb::Coord o = leaf.origin();
                origins[3 * i] = o[0], origins[3 * i + 1] = o[1], origins[3 * i + 2] = o[2];
            }
            if (values) std::memcpy(values + Leaf::SIZE * i, leaf.buffer().data(), Leaf::SIZE * sizeof(float));
            if (masks)
                for (openvdb::Index w = 0; w < Leaf::NodeMaskType::WORD_COUNT; ++w)
                    masks[Leaf::NodeMaskType::WORD_COUNT * i + w] = leaf.getValueMask().template getWord<uint64_t>(w);
        }
        return AVDB_OK;
    });
}

int avdb_grid_sample(const avdb_grid *g, const double *xyz, size_t n, int space, int order, float *out) {
    return guard([&]() {
        const openvdb::FloatGrid &grid = float_grid(g);
        if (order != 0 && order != 1) throw openvdb::ValueError("sample order must be 0 or 1");
        const openvdb::math::Transform &t = grid.constTransform();
        tbb::parallel_for(tbb::blocked_range<size_t>(0, n, 4096), [&](const tbb::blocked_range<size_t> &r) {
            openvdb::FloatGrid::ConstAccessor acc = grid.getConstAccessor();
            for (size_t i = r.begin(); i != r.end(); ++i) {
                openvdb::Vec3d p(xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2]);
                if (space == 1) p = t.worldToIndex(p);
                out[i] = order == 0 ? openvdb::tools::PointSampler::sample(acc, p)
                                    : openvdb::tools::BoxSampler::sample(acc, p);
            }
        });
        return AVDB_OK;
    });
}

avdb_metamap *avdb_grid_metadata(avdb_grid *g) {
    return handle_of(static_cast<openvdb::MetaMap *>(g->base.get()));
}

const avdb_metamap *avdb_grid_metadata_const(const avdb_grid *g) {
    return reinterpret_cast<const avdb_metamap *>(static_cast<const openvdb::MetaMap *>(g->base.get()));
}

// ---- metadata -------------------------------------------------------------

avdb_metamap *avdb_metamap_new(void) {
    return guard_ptr<avdb_metamap>([]() { return handle_of(new openvdb::MetaMap()); });
}

void avdb_metamap_free(avdb_metamap *m) { delete meta_of(m); }

size_t avdb_meta_count(const avdb_metamap *m) { return meta_of(m)->metaCount(); }

char *avdb_meta_key(const avdb_metamap *m, size_t i) {
    return guard_ptr<char>([&]() -> char * {
        auto it = meta_of(m)->beginMeta();
        for (size_t k = 0; k < i && it != meta_of(m)->endMeta(); ++k) ++it;
        if (it == meta_of(m)->endMeta()) return nullptr;
        return dup_string(it->first);
    });
}

int avdb_meta_kind(const avdb_metamap *m, const char *key) {
    openvdb::Metadata::ConstPtr meta = (*meta_of(m))[key];
    if (!meta) return AVDB_META_NONE;
    const openvdb::Metadata *p = meta.get();
    if (dynamic_cast<const openvdb::StringMetadata *>(p)) return AVDB_META_STRING;
    if (dynamic_cast<const openvdb::BoolMetadata *>(p)) return AVDB_META_BOOL;
    if (dynamic_cast<const openvdb::Int32Metadata *>(p)) return AVDB_META_INT32;
    if (dynamic_cast<const openvdb::Int64Metadata *>(p)) return AVDB_META_INT64;
    if (dynamic_cast<const openvdb::FloatMetadata *>(p)) return AVDB_META_FLOAT;
    if (dynamic_cast<const openvdb::DoubleMetadata *>(p)) return AVDB_META_DOUBLE;
    if (dynamic_cast<const openvdb::Vec3IMetadata *>(p)) return AVDB_META_VEC3I;
    if (dynamic_cast<const openvdb::Vec3DMetadata *>(p)) return AVDB_META_VEC3D;
    return AVDB_META_OTHER;
}

char *avdb_meta_type_name(const avdb_metamap *m, const char *key) {
    return guard_ptr<char>([&]() -> char * {
        openvdb::Metadata::ConstPtr meta = (*meta_of(m))[key];
        if (!meta) return nullptr;
        return dup_string(meta->typeName());
    });
}

int avdb_meta_remove(avdb_metamap *m, const char *key) {
    return guard([&]() {
        meta_of(m)->removeMeta(key);
        return AVDB_OK;
    });
}

int avdb_meta_set_string(avdb_metamap *m, const char *key, const char *value, size_t len) {
    return set_meta<std::string>(m, key, std::string(value, len));
}
int avdb_meta_set_bool(avdb_metamap *m, const char *key, int v) { return set_meta<bool>(m, key, v != 0); }
int avdb_meta_set_int32(avdb_metamap *m, const char *key, int32_t v) { return set_meta<int32_t>(m, key, v); }
int avdb_meta_set_int64(avdb_metamap *m, const char *key, int64_t v) { return set_meta<int64_t>(m, key, v); }
int avdb_meta_set_float(avdb_metamap *m, const char *key, float v) { return set_meta<float>(m, key, v); }
int avdb_meta_set_double(avdb_metamap *m, const char *key, double v) { return set_meta<double>(m, key, v); }
int avdb_meta_set_vec3i(avdb_metamap *m, const char *key, const int32_t v[3]) {
    return set_meta<openvdb::Vec3i>(m, key, openvdb::Vec3i(v[0], v[1], v[2]));
}
int avdb_meta_set_vec3d(avdb_metamap *m, const char *key, const double v[3]) {
    return set_meta<openvdb::Vec3d>(m, key, openvdb::Vec3d(v[0], v[1], v[2]));
}

int avdb_meta_get_string(const avdb_metamap *m, const char *key, char **value, size_t *len) {
    return guard([&]() {
        int rc;
        auto *t = typed<std::string>(m, key, &rc);
        if (t) {
            *value = dup_string(t->value());
            *len = t->value().size();
        }
        return rc;
    });
}
int avdb_meta_get_bool(const avdb_metamap *m, const char *key, int *value) {
    bool b = false;
    int rc = get_meta<bool>(m, key, &b);
    *value = b ? 1 : 0;
    return rc;
}
int avdb_meta_get_int32(const avdb_metamap *m, const char *key, int32_t *v) { return get_meta<int32_t>(m, key, v); }
int avdb_meta_get_int64(const avdb_metamap *m, const char *key, int64_t *v) { return get_meta<int64_t>(m, key, v); }
int avdb_meta_get_float(const avdb_metamap *m, const char *key, float *v) { return get_meta<float>(m, key, v); }
int avdb_meta_get_double(const avdb_metamap *m, const char *key, double *v) { return get_meta<double>(m, key, v); }
int avdb_meta_get_vec3i(const avdb_metamap *m, const char *key, int32_t v[3]) {
    openvdb::Vec3i x;
    int rc = get_meta<openvdb::Vec3i>(m, key, &x);
    if (rc == AVDB_OK) v[0] = x[0], v[1] = x[1], v[2] = x[2];
    return rc;
}
int avdb_meta_get_vec3d(const avdb_metamap *m, const char *key, double v[3]) {
    openvdb::Vec3d x;
    int rc = get_meta<openvdb::Vec3d>(m, key, &x);
    if (rc == AVDB_OK) v[0] = x[0], v[1] = x[1], v[2] = x[2];
    return rc;
}

// ---- files -----------------------------------------------------------------

int avdb_write(const char *path, avdb_grid *const *grids, size_t n, const avdb_metamap *file_meta, uint32_t compression) {
    return guard([&]() {
        openvdb::GridCPtrVec vec;
        for (size_t i = 0; i < n; ++i) vec.push_back(grids[i]->base);
        openvdb::io::File file(path);
        file.setCompression(compression);
        if (file_meta)
            file.write(vec, *meta_of(file_meta));
        else
            file.write(vec);
        file.close();
        return AVDB_OK;
    });
}

avdb_file *avdb_file_open(const char *path, int delayed_load) {
    return guard_ptr<avdb_file>([&]() {
        std::unique_ptr<openvdb::io::File> f(new openvdb::io::File(path));
        f->open(delayed_load != 0);
        return new avdb_file{std::move(f)};
    });
}

void avdb_file_close(avdb_file *f) {
    if (!f) return;
    try {
        if (f->file->isOpen()) f->file->close();
    } catch (...) {
    }
    delete f;
}

char *avdb_file_version(const avdb_file *f) {
    return guard_ptr<char>([&]() { return dup_string(f->file->version()); });
}

size_t avdb_file_grid_count(const avdb_file *f) {
    size_t n = 0;
    guard([&]() {
        for (auto it = f->file->beginName(); it != f->file->endName(); ++it) ++n;
        return AVDB_OK;
    });
    return n;
}

char *avdb_file_grid_name(const avdb_file *f, size_t i) {
    return guard_ptr<char>([&]() -> char * {
        size_t k = 0;
        for (auto it = f->file->beginName(); it != f->file->endName(); ++it, ++k)
            if (k == i) return dup_string(*it);
        return nullptr;
    });
}

char *avdb_file_grid_type(const avdb_file *f, const char *name) {
    return guard_ptr<char>([&]() { return dup_string(f->file->readGridMetadata(name)->type()); });
}

avdb_metamap *avdb_file_metadata(const avdb_file *f) {
    return guard_ptr<avdb_metamap>([&]() {
        openvdb::MetaMap::Ptr m = f->file->getMetadata();
        auto *out = new openvdb::MetaMap();
        if (m) *out = *m;
        return handle_of(out);
    });
}

avdb_grid *avdb_file_read_grid_metadata(const avdb_file *f, const char *name) {
    return guard_ptr<avdb_grid>([&]() {
        openvdb::GridBase::Ptr g = f->file->readGridMetadata(name);
        return new avdb_grid{g, openvdb::gridPtrCast<openvdb::FloatGrid>(g)};
    });
}

avdb_grid *avdb_file_read_grid(avdb_file *f, const char *name) {
    avdb_grid *out = nullptr;
    int rc = guard([&]() {
        openvdb::GridBase::Ptr g = f->file->readGrid(name);
        openvdb::FloatGrid::Ptr fg = openvdb::gridPtrCast<openvdb::FloatGrid>(g);
        if (!fg) {
            set_error("grid '" + std::string(name) + "' is " + g->type() + ", not a FloatGrid");
            return static_cast<int>(AVDB_WRONG_TYPE);
        }
        out = new avdb_grid{g, fg};
        return static_cast<int>(AVDB_OK);
    });
    return rc == AVDB_OK ? out : nullptr;
}

} // extern "C"
