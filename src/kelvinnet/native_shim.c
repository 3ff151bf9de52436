/* What numba's compiled code calls besides the Python C API, which its own runtime
   provides when numba is imported.  kelvinnet's kernels report failures by return flags
   and allocate nothing, so these run only on an exception path: there they hand the
   exception to Python as numba does (the GIL, then the exception object unpickled and
   set), and record it for the caller to raise.  A library whose code needs any other
   runtime function (an allocation, say) fails to load, and numba's code is used.
   kelvinnet/native.py compiles this file once per machine and links it into every
   library it writes.  The Python C API is declared here rather than included, so that
   a machine without Python's headers builds it too: every function declared is in
   CPython's stable ABI, on LP64 platforms (Py_ssize_t is long). */

#include <stdlib.h>
#include <string.h>
typedef struct _object PyObject;
typedef int PyGILState_STATE;
extern PyGILState_STATE PyGILState_Ensure(void);
extern void PyGILState_Release(PyGILState_STATE);
extern PyObject *PyImport_ImportModule(const char *);
extern PyObject *PyObject_CallMethod(PyObject *, const char *, const char *, ...);
extern PyObject *PyTuple_GetItem(PyObject *, long);
extern PyObject *PyBytes_FromStringAndSize(const char *, long);
extern long PyTuple_Size(PyObject *);
extern void PyErr_SetObject(PyObject *, PyObject *);
extern void PyErr_SetString(PyObject *, const char *);
extern void Py_IncRef(PyObject *);
extern void Py_DecRef(PyObject *);
extern PyObject *PyExc_RuntimeError;

int kelvinnet_raised = 0;

void numba_gil_ensure(PyGILState_STATE *s) { *s = PyGILState_Ensure(); }
void numba_gil_release(PyGILState_STATE *s) { PyGILState_Release(*s); }

PyObject *numba_unpickle(const char *data, int n, const char *hashed) {
    PyObject *pickle = PyImport_ImportModule("pickle");
    PyObject *out = NULL;
    (void)hashed;
    PyObject *bytes = PyBytes_FromStringAndSize(data, (long)n);
    if (pickle != NULL && bytes != NULL) {
        out = PyObject_CallMethod(pickle, "loads", "O", bytes);
    }
    if (bytes != NULL) Py_DecRef(bytes);
    if (pickle != NULL) Py_DecRef(pickle);
    return out;
}

int numba_do_raise(PyObject *packed) {
    kelvinnet_raised += 1;
    if (packed != NULL && PyTuple_Size(packed) >= 2) {
        PyErr_SetObject(PyTuple_GetItem(packed, 0), PyTuple_GetItem(packed, 1));
    } else {
        PyErr_SetString(PyExc_RuntimeError, "compiled kelvinnet code raised an exception");
    }
    return 0;
}

PyObject *numba_runtime_build_excinfo_struct(PyObject *gv, PyObject *args) {
    (void)gv; (void)args;
    kelvinnet_raised += 1;
    PyErr_SetString(PyExc_RuntimeError, "compiled kelvinnet code raised an exception");
    return NULL;
}

void NRT_Free(void *p) { free(p); }
void NRT_MemInfo_call_dtor(void *mi) { (void)mi; }

/* A kernel's call from Python (Kernel.__call__): its arguments packed into the entry
   point's int64 block here, through the buffer protocol, at a fraction of what the
   same checks cost in Python.  spec: two characters per argument, the buffer format
   ('d' float64, 'l' int64, 'i' int32, 'B' uint8, '?' bool) and the dimension ('0': a
   number).  Holds the GIL, as numba's njit functions do. */
typedef struct {
    void *buf; PyObject *obj; long len; long itemsize; int readonly; int ndim;
    char *format; long *shape; long *strides; long *suboffsets; void *internal;
} kn_buffer;
extern int PyObject_GetBuffer(PyObject *, kn_buffer *, int);
extern void PyBuffer_Release(kn_buffer *);
extern int PyBuffer_IsContiguous(const kn_buffer *, char);
extern long long PyLong_AsLongLong(PyObject *);
extern double PyFloat_AsDouble(PyObject *);
extern PyObject *PyErr_Occurred(void);
extern void PyErr_Clear(void);
extern PyObject *PyErr_Format(PyObject *, const char *, ...);
extern PyObject *PyLong_FromLongLong(long long);
extern PyObject *PyFloat_FromDouble(double);
extern PyObject *PyExc_TypeError;
extern long long kelvinnet_entry(void *);
extern struct _object _Py_NoneStruct;

#define KN_SLOTS 64
#define KN_ARGS 32
#define KN_BUF_FORMAT_STRIDES 0x001c  /* PyBUF_FORMAT | PyBUF_STRIDES */

static const char *kn_name(char c) {
    switch (c) {
    case 'd': return "float64"; case 'l': return "int64"; case 'i': return "int32";
    case 'B': return "uint8"; default: return "bool";
    }
}

static char kn_native_order(void) {
    const int one = 1;
    return *(const char *)&one == 1 ? '<' : '>';
}

static long kn_itemsize(char c) {
    return c == 'd' || c == 'l' ? 8 : c == 'i' ? 4 : 1;
}

static PyObject *kn_call(PyObject *args, const char *spec, const char *kind, int returns) {
    long long blk[KN_SLOTS];
    kn_buffer views[KN_ARGS];
    int held = 0, slot = 0, i, d;
    long n = PyTuple_Size(args);
    long want = (long)(strlen(spec) / 2);
    PyObject *out = NULL;
    if (n != want) {
        return PyErr_Format(PyExc_TypeError, "%s: %ld arguments, not %ld", kind, want, n);
    }
    for (i = 0; i < n; i++) {
        PyObject *v = PyTuple_GetItem(args, i);
        char c = spec[2 * i];
        int ndim = spec[2 * i + 1] - '0';
        if (ndim == 0) {
            if (c == 'd') {
                double x = PyFloat_AsDouble(v);
                memcpy(&blk[slot], &x, sizeof x);
            } else {
                blk[slot] = PyLong_AsLongLong(v);
            }
            if (PyErr_Occurred() != NULL) {
                PyErr_Clear();
                PyErr_Format(PyExc_TypeError, "%s: argument %d must be a number (%s)", kind,
                             i, c == 'd' ? "float" : "integer");
                goto done;
            }
            slot += 1;
            continue;
        }
        kn_buffer *view = &views[held];
        if (PyObject_GetBuffer(v, view, KN_BUF_FORMAT_STRIDES) != 0) {
            PyErr_Clear();
            goto wrong;
        }
        held += 1;
        {
            const char *f = view->format;
            /* native byte order, however the exporter spells it ('<d' for a float64
               array numpy made from a ctypes buffer, say) */
            if (f != NULL && (f[0] == '@' || f[0] == '=' || f[0] == kn_native_order())) {
                f += 1;
            }
            int same = f != NULL && (f[0] == c || (c == 'l' && f[0] == 'q')) && f[1] == 0;
            if (!same || view->itemsize != kn_itemsize(c) || view->ndim != ndim
                    || !PyBuffer_IsContiguous(view, 'C')) {
                goto wrong;
            }
        }
        blk[slot] = (long long)view->buf;
        for (d = 0; d < ndim; d++) {
            blk[slot + 1 + d] = view->shape[d];
        }
        slot += 1 + ndim;
        continue;
    wrong:
        PyErr_Format(PyExc_TypeError, "%s: argument %d must be a C-contiguous %s array of "
                     "%d dimension(s)", kind, i, kn_name(c), ndim);
        goto done;
    }
    {
        int before = kelvinnet_raised;
        if (returns == 2) {
            double r = ((double (*)(void *))kelvinnet_entry)(blk);
            out = kelvinnet_raised != before ? NULL : PyFloat_FromDouble(r);
        } else {
            long long r = kelvinnet_entry(blk);
            if (kelvinnet_raised != before) {
                out = NULL;
            } else if (returns == 0) {
                out = (PyObject *)&_Py_NoneStruct;
                Py_IncRef(out);
            } else {
                out = PyLong_FromLongLong(r);
            }
        }
        if (out == NULL && PyErr_Occurred() == NULL) {
            PyErr_Format(PyExc_RuntimeError, "compiled kelvinnet code raised an exception");
        }
    }
done:
    while (held > 0) {
        PyBuffer_Release(&views[--held]);
    }
    return out;
}

/* The kernel as a Python builtin function (no ctypes between Python and kn_call): its
   self is the tuple (spec, kind, returns). */
typedef struct {
    const char *name; PyObject *(*meth)(PyObject *, PyObject *); int flags; const char *doc;
} kn_methoddef;
extern PyObject *PyCFunction_NewEx(kn_methoddef *, PyObject *, PyObject *);
extern char *PyBytes_AsString(PyObject *);
extern long PyLong_AsLong(PyObject *);

static PyObject *kn_builtin(PyObject *self, PyObject *args) {
    return kn_call(args, PyBytes_AsString(PyTuple_GetItem(self, 0)),
                   PyBytes_AsString(PyTuple_GetItem(self, 1)),
                   (int)PyLong_AsLong(PyTuple_GetItem(self, 2)));
}

static kn_methoddef kn_def = {"kelvinnet_kernel", kn_builtin, 0x0001 /* METH_VARARGS */, NULL};

PyObject *kelvinnet_function(PyObject *self) {
    return PyCFunction_NewEx(&kn_def, self, NULL);
}
