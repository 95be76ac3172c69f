/* rigvbus native fast path: the ring read, the publish and the doorbell wait in C.
 *
 * The ring layout, the locking and the doorbell protocol are those of rig/bus/vbus.py (its
 * module docstring is the specification); this module only does the common cases faster:
 *   - Ring.publish(msgs, bell_fds, gen): classic 11-bit data frames of <= 8 bytes, under the
 *     channel flock, when the lock is free and the member list is unchanged. Anything else
 *     returns a code and vbus.py's Python path does it.
 *   - Ring.read(): the next frame for this member as a can.Message, or None.
 *   - Ring.recv(timeout): read, else wait on the doorbell socket with ppoll (GIL released).
 * A writer fills its slots, then publishes by a release store of the head; a reader loads the
 * head with acquire, copies a slot and re-reads the head to detect being overtaken.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <structmember.h>

#include <errno.h>
#include <poll.h>
#include <sched.h>
#include <stdint.h>
#include <string.h>
#include <sys/file.h>
#include <sys/socket.h>
#include <time.h>

#define HEADER_SIZE 4096
#define SLOT_SIZE 96
#define DATA_OFFSET 32
#define HEAD_OFF 16
#define LAST_TS_OFF 24
#define GEN_OFF 32
#define CLOCK_STEP_S 1.0
#define SPIN_FAILS_MAX 4
#define SPIN_SKIP_WAITS 200
#define SPIN_CONTENDED_S 200e-6 /* a sched_yield this long ran another task (a CFS slice) */
#define LONG_WAIT_S 0.1 /* recv waits at least this long block in recv(); shorter ones ppoll */

/* publish() result codes (no side effect unless stated) */
#define PUB_PYTHON -1   /* a frame needs the Python path (unusual flags, long, bad data) */
#define PUB_LOCKED -2   /* the channel lock is held by another member */
#define PUB_RESCAN -3   /* the member list changed: rescan under the lock (lock released) */

struct Filter {
    uint32_t id, mask;
    int ext; /* -1: either */
};

typedef struct {
    PyObject_HEAD
    Py_buffer view;
    int have_view;
    int closing;
    int busy;
    int lock_fd;
    int rx_fd;
    uint64_t nslots;
    uint32_t member_id;
    uint64_t next;
    uint64_t overrun;
    int receive_own;
    int fast_message;
    Py_ssize_t slot_off[12]; /* Message's slot offsets in MESSAGE_SLOTS order (0: use setattr) */
    double rcvtimeo; /* SO_RCVTIMEO now set on rx_fd [s] (0: none, -1: unknown) */
    double spin_s; /* recv polls the ring head this long before it sleeps on the doorbell */
    int spin_fails; /* spins in a row that ended without a frame */
    int spin_skip;  /* waits left without spinning */
    PyObject *channel;
    PyObject *message_type;
    PyObject *filters; /* None or tuple of (can_id, mask, extended or None) */
    int nfilters; /* parsed filters (0: accept everything) */
    struct Filter *fv;
} RingObject;

static PyObject *empty_tuple;
/* the Message attributes build_message sets, in this order */
static const char *MESSAGE_SLOTS[12] = {"timestamp", "arbitration_id", "is_extended_id",
    "is_remote_frame", "is_error_frame", "channel", "dlc", "data", "is_fd", "is_rx",
    "bitrate_switch", "error_state_indicator"};
static PyObject *s_timestamp, *s_arbitration_id, *s_is_extended_id, *s_is_remote_frame,
    *s_is_error_frame, *s_channel, *s_dlc, *s_data, *s_is_fd, *s_is_rx, *s_bitrate_switch,
    *s_error_state_indicator;

static inline uint8_t *ring_base(RingObject *self) { return (uint8_t *)self->view.buf; }

static int ring_usable(RingObject *self) {
    if (!self->have_view || self->closing) {
        PyErr_SetString(PyExc_ValueError, "rigvbus ring is closed");
        return 0;
    }
    return 1;
}

static void release_view(RingObject *self) {
    if (self->have_view) {
        PyBuffer_Release(&self->view);
        self->have_view = 0;
    }
}

static int Ring_init(RingObject *self, PyObject *args, PyObject *kwds) {
    static char *kwlist[] = {"mm", "lock_fd", "rx_fd", "nslots", "member_id", "next", "channel",
                             "receive_own", "message_type", "fast_message", NULL};
    PyObject *mm, *channel, *mtype;
    int lock_fd, rx_fd, receive_own, fast_message;
    unsigned long long nslots, next;
    unsigned int member_id;
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "OiiKIKOpOp", kwlist, &mm, &lock_fd, &rx_fd,
                                     &nslots, &member_id, &next, &channel, &receive_own, &mtype,
                                     &fast_message))
        return -1;
    if (self->have_view) {
        PyErr_SetString(PyExc_RuntimeError, "Ring already initialised");
        return -1;
    }
    if (PyObject_GetBuffer(mm, &self->view, PyBUF_WRITABLE) < 0) return -1;
    self->have_view = 1;
    if (nslots < 16 || (uint64_t)self->view.len < HEADER_SIZE + nslots * SLOT_SIZE) {
        release_view(self);
        PyErr_SetString(PyExc_ValueError, "mapping smaller than the ring it should hold");
        return -1;
    }
    self->lock_fd = lock_fd;
    self->rx_fd = rx_fd;
    self->nslots = nslots;
    self->member_id = member_id;
    self->next = next;
    self->receive_own = receive_own;
    self->fast_message = fast_message;
    self->rcvtimeo = -1.0;
    /* Where each __slots__ attribute lives in a Message: what its member descriptor would
     * write, done directly. Any surprise (not a plain object slot) keeps setattr. */
    memset(self->slot_off, 0, sizeof self->slot_off);
    if (fast_message && PyType_Check(mtype)) {
        Py_ssize_t off[12];
        int ok = 1;
        for (int k = 0; k < 12 && ok; k++) {
            PyObject *d = PyObject_GetAttrString(mtype, MESSAGE_SLOTS[k]);
            if (d == NULL) {
                PyErr_Clear();
                ok = 0;
                break;
            }
            if (Py_IS_TYPE(d, &PyMemberDescr_Type)) {
                PyMemberDef *m = ((PyMemberDescrObject *)d)->d_member;
                ok = m->type == T_OBJECT_EX && !(m->flags & READONLY) && m->offset > 0 &&
                     ((PyMemberDescrObject *)d)->d_common.d_type == (PyTypeObject *)mtype;
                off[k] = m->offset;
            } else {
                ok = 0;
            }
            Py_DECREF(d);
        }
        if (ok) memcpy(self->slot_off, off, sizeof off);
    }
    Py_INCREF(channel);
    Py_XSETREF(self->channel, channel);
    Py_INCREF(mtype);
    Py_XSETREF(self->message_type, mtype);
    Py_INCREF(Py_None);
    Py_XSETREF(self->filters, Py_None);
    return 0;
}

static void Ring_dealloc(RingObject *self) {
    release_view(self);
    Py_XDECREF(self->channel);
    Py_XDECREF(self->message_type);
    Py_XDECREF(self->filters);
    PyMem_Free(self->fv);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* ------------------------------------------------------------------------------ reading */

static int accepts(RingObject *self, uint32_t arb, uint8_t flags) {
    int ext = flags & 1;
    for (int k = 0; k < self->nfilters; k++) {
        if (self->fv[k].ext >= 0 && self->fv[k].ext != ext) continue;
        if (!((arb ^ self->fv[k].id) & self->fv[k].mask)) return 1;
    }
    return 0;
}

static int set_attr(PyObject *obj, PyObject *name, PyObject *value) {
    if (value == NULL) return -1;
    int rc = PyObject_SetAttr(obj, name, value);
    Py_DECREF(value);
    return rc;
}

static PyObject *build_message(RingObject *self, double ts, uint32_t arb, uint8_t flags,
                               uint8_t dlc, const uint8_t *data, uint8_t length, int own) {
    PyObject *ext = PyBool_FromLong(flags & 1), *rtr = PyBool_FromLong(flags & 2),
             *err = PyBool_FromLong(flags & 4), *fd = PyBool_FromLong(flags & 8),
             *brs = PyBool_FromLong(flags & 16), *esi = PyBool_FromLong(flags & 32),
             *rx = PyBool_FromLong(!own);
    if (!self->fast_message) { /* python-can's Message changed its slots: use __init__ */
        PyObject *msg = PyObject_CallFunction(self->message_type, "dIOOOOIy#OOOO", ts, arb, ext,
                                              rtr, err, self->channel, (unsigned)dlc,
                                              (const char *)data, (Py_ssize_t)length, fd, rx,
                                              brs, esi);
        Py_DECREF(ext); Py_DECREF(rtr); Py_DECREF(err); Py_DECREF(fd);
        Py_DECREF(brs); Py_DECREF(esi); Py_DECREF(rx);
        return msg;
    }
    PyTypeObject *tp = (PyTypeObject *)self->message_type;
    PyObject *msg = tp->tp_new(tp, empty_tuple, NULL);
    if (msg == NULL) return NULL;
    if (self->slot_off[0]) {
        PyObject *v[12] = {PyFloat_FromDouble(ts), PyLong_FromUnsignedLong(arb), ext, rtr, err,
                           Py_NewRef(self->channel), PyLong_FromLong(dlc),
                           PyByteArray_FromStringAndSize((const char *)data, length), fd, rx,
                           brs, esi};
        int failed = 0;
        for (int k = 0; k < 12; k++) {
            if (v[k] == NULL) {
                failed = 1;
                continue;
            }
            PyObject **slot = (PyObject **)((char *)msg + self->slot_off[k]);
            Py_XSETREF(*slot, v[k]);
        }
        if (failed) {
            Py_DECREF(msg);
            return NULL;
        }
        return msg;
    }
    if (set_attr(msg, s_timestamp, PyFloat_FromDouble(ts)) < 0 ||
        set_attr(msg, s_arbitration_id, PyLong_FromUnsignedLong(arb)) < 0 ||
        set_attr(msg, s_is_extended_id, ext) < 0 ||
        set_attr(msg, s_is_remote_frame, rtr) < 0 ||
        set_attr(msg, s_is_error_frame, err) < 0 ||
        set_attr(msg, s_channel, Py_NewRef(self->channel)) < 0 ||
        set_attr(msg, s_dlc, PyLong_FromLong(dlc)) < 0 ||
        set_attr(msg, s_data, PyByteArray_FromStringAndSize((const char *)data, length)) < 0 ||
        set_attr(msg, s_is_fd, fd) < 0 ||
        set_attr(msg, s_is_rx, rx) < 0 ||
        set_attr(msg, s_bitrate_switch, brs) < 0 ||
        set_attr(msg, s_error_state_indicator, esi) < 0) {
        Py_DECREF(msg);
        return NULL;
    }
    return msg;
}

/* Next frame for this member, None when caught up, NULL on error. */
static PyObject *read_one(RingObject *self) {
    uint8_t *base = ring_base(self);
    uint64_t *headp = (uint64_t *)(base + HEAD_OFF);
    uint64_t nslots = self->nslots;
    uint8_t data[64];
    for (;;) {
        uint64_t r = self->next;
        uint64_t head = __atomic_load_n(headp, __ATOMIC_ACQUIRE);
        if (r >= head) Py_RETURN_NONE;
        if (head - r >= nslots) { /* overtaken: skip to half a ring behind the head */
            uint64_t newr = head - nslots / 2;
            self->overrun += newr - r;
            self->next = newr;
            continue;
        }
        const uint8_t *slot = base + HEADER_SIZE + (r % nslots) * SLOT_SIZE;
        double ts;
        uint32_t sender, arb;
        memcpy(&ts, slot + 8, 8);
        memcpy(&sender, slot + 16, 4);
        memcpy(&arb, slot + 20, 4);
        uint8_t flags = slot[24], dlc = slot[25], length = slot[26];
        if (length > 64) length = 64;
        memcpy(data, slot + DATA_OFFSET, length);
        self->next = r + 1;
        if (__atomic_load_n(headp, __ATOMIC_ACQUIRE) - r >= nslots) {
            self->overrun += 1; /* overwritten while we copied it */
            continue;
        }
        int own = sender == self->member_id;
        if (own && !self->receive_own) continue;
        if (self->nfilters && !accepts(self, arb, flags)) continue;
        return build_message(self, ts, arb, flags, dlc, data, length, own);
    }
}

static PyObject *Ring_read(RingObject *self, PyObject *unused) {
    if (!ring_usable(self)) return NULL;
    return read_one(self);
}

static void drain_bells(int fd) {
    char buf[16];
    while (recv(fd, buf, sizeof buf, MSG_DONTWAIT) >= 0) {
    }
}

static double mono_now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + (double)t.tv_nsec * 1e-9;
}

/* After a wait without the GIL: 1 (error set) if close() came meanwhile; the mapping is
 * released by the last waiter out. */
static int closed_after_wait(RingObject *self) {
    if (!self->closing) return 0;
    if (!self->busy) release_view(self);
    PyErr_SetString(PyExc_ValueError, "rigvbus ring is closed");
    return 1;
}

/* Poll the head until spin_end (monotonic s) for a frame: a frame expected within
 * microseconds (a lockstep answer) otherwise costs a sleep and a wake-up of an idle vCPU,
 * several times the frame's own cost. Returns the frame, None, or NULL (closed). Spins that
 * keep ending empty (the peer is slow), or a yield that ran another task for a time slice
 * (spinning would starve the peer on a busy machine), turn spinning off for SPIN_SKIP_WAITS
 * waits. */
static PyObject *spin_for_frame(RingObject *self, double spin_end) {
    if (self->spin_skip > 0) {
        self->spin_skip--;
        Py_RETURN_NONE;
    }
    const uint64_t *headp = (const uint64_t *)(ring_base(self) + HEAD_OFF);
    int contended = 0;
    for (;;) {
        int arrived = 0;
        self->busy++;
        Py_BEGIN_ALLOW_THREADS
        double before = mono_now(), after;
        do {
            if (__atomic_load_n(headp, __ATOMIC_ACQUIRE) > self->next) {
                arrived = 1;
                break;
            }
            sched_yield(); /* not pause: on a busy CPU the peer may be queued right here */
            after = mono_now();
            if (after - before > SPIN_CONTENDED_S) {
                contended = 1; /* the yield ran someone else: this CPU is wanted */
                break;
            }
            before = after;
        } while (after < spin_end);
        Py_END_ALLOW_THREADS
        self->busy--;
        if (closed_after_wait(self)) return NULL;
        if (!arrived) break;
        PyObject *msg = read_one(self);
        if (msg != Py_None) {
            self->spin_fails = 0;
            return msg;
        }
        Py_DECREF(msg); /* only filtered frames: spin on */
    }
    if (contended || ++self->spin_fails >= SPIN_FAILS_MAX) {
        self->spin_fails = 0;
        self->spin_skip = SPIN_SKIP_WAITS;
    }
    Py_RETURN_NONE;
}

/* recv(timeout=None): next frame, or None after timeout seconds (None: wait forever). */
static PyObject *Ring_recv(RingObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs > 1) {
        PyErr_SetString(PyExc_TypeError, "recv() takes at most one argument");
        return NULL;
    }
    if (!ring_usable(self)) return NULL;
    double timeout = -1.0; /* < 0: forever */
    if (nargs == 1 && args[0] != Py_None) {
        timeout = PyFloat_AsDouble(args[0]);
        if (timeout == -1.0 && PyErr_Occurred()) return NULL;
        if (timeout != timeout) {
            PyErr_SetString(PyExc_ValueError, "timeout is NaN");
            return NULL;
        }
        if (timeout < 0) timeout = 0;
    }
    PyObject *msg = read_one(self);
    if (msg != Py_None) return msg;
    Py_DECREF(msg);
    if (timeout == 0) { /* no waiting: drain the doorbells and look once more */
        drain_bells(self->rx_fd);
        return read_one(self);
    }
    double start = mono_now();
    double deadline = timeout < 0 ? 0 : start + timeout;
    if (self->spin_s > 0) {
        double spin_end = start + self->spin_s;
        if (timeout >= 0 && deadline < spin_end) spin_end = deadline;
        msg = spin_for_frame(self, spin_end);
        if (msg != Py_None) return msg; /* a frame, or NULL: closed meanwhile */
        Py_DECREF(msg);
    }
    for (;;) {
        struct timespec ts, *tsp = NULL;
        double remaining = -1.0;
        if (timeout >= 0) {
            remaining = deadline - mono_now();
            if (remaining <= 0) Py_RETURN_NONE;
            ts.tv_sec = (time_t)remaining;
            ts.tv_nsec = (long)((remaining - (double)ts.tv_sec) * 1e9);
            tsp = &ts;
        }
        int rc, saved;
        struct pollfd pfd = {self->rx_fd, POLLIN, 0};
        if (remaining < 0 || remaining >= LONG_WAIT_S) {
            /* Long or endless wait: one blocking recv on the doorbell (a wake-up from ppoll
             * and then a recv costs more on a cold CPU). SO_RCVTIMEO runs on the timer wheel,
             * late by up to 1/8 of it, so it covers 85 % (less 10 ms, in 10 ms steps) and the
             * rest of the wait is done with ppoll, as in vbus.py. */
            double bound = remaining < 0 ? 0.0 : (double)(long)(remaining * 85 - 1) / 100;
            if (remaining >= 0 && bound < 1e-3) bound = 1e-3;
            if (bound != self->rcvtimeo) {
                struct timeval tv = {(time_t)bound, (long)((bound - (double)(time_t)bound) * 1e6)};
                if (setsockopt(self->rx_fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv) < 0)
                    return PyErr_SetFromErrno(PyExc_OSError);
                self->rcvtimeo = bound;
            }
            char buf[16];
            self->busy++;
            Py_BEGIN_ALLOW_THREADS
            rc = (int)recv(self->rx_fd, buf, sizeof buf, 0);
            saved = errno;
            Py_END_ALLOW_THREADS
            self->busy--;
            if (rc < 0 && (saved == EAGAIN || saved == EWOULDBLOCK)) rc = 0; /* bound ran out */
            pfd.revents = 0;
        } else {
            self->busy++;
            Py_BEGIN_ALLOW_THREADS
            rc = ppoll(&pfd, 1, tsp, NULL);
            saved = errno;
            Py_END_ALLOW_THREADS
            self->busy--;
            if (rc > 0 && !(pfd.revents & (POLLERR | POLLNVAL))) drain_bells(self->rx_fd);
        }
        if (closed_after_wait(self)) return NULL;
        if (rc < 0) {
            if (saved != EINTR) {
                errno = saved;
                return PyErr_SetFromErrno(PyExc_OSError);
            }
            if (PyErr_CheckSignals() < 0) return NULL;
        } else if (pfd.revents & (POLLERR | POLLNVAL)) {
            errno = EBADF;
            return PyErr_SetFromErrno(PyExc_OSError);
        }
        msg = read_one(self);
        if (msg != Py_None) return msg;
        Py_DECREF(msg);
    }
}

/* ------------------------------------------------------------------------------ sending */

typedef struct {
    uint32_t arb;
    uint8_t flags, length;
    uint8_t data[8];
} Frame;

static int getbool(PyObject *obj, PyObject *name, int *out) {
    PyObject *v = PyObject_GetAttr(obj, name);
    if (v == NULL) return -1;
    *out = PyObject_IsTrue(v);
    Py_DECREF(v);
    return *out < 0 ? -1 : 0;
}

/* 1: a common frame filled in; 0: needs the Python path; -1: error set */
static int frame_of(PyObject *msg, Frame *f) {
    int fd, rtr, err, ext;
    if (getbool(msg, s_is_fd, &fd) < 0 || getbool(msg, s_is_remote_frame, &rtr) < 0 ||
        getbool(msg, s_is_error_frame, &err) < 0 || getbool(msg, s_is_extended_id, &ext) < 0)
        return -1;
    if (fd || rtr || err) return 0;
    PyObject *arb = PyObject_GetAttr(msg, s_arbitration_id);
    if (arb == NULL) return -1;
    if (!PyLong_Check(arb)) {
        Py_DECREF(arb);
        return 0;
    }
    long a = PyLong_AsLong(arb);
    Py_DECREF(arb);
    if (a == -1 && PyErr_Occurred()) {
        PyErr_Clear();
        return 0;
    }
    if (a < 0 || a > 0x7FF) return 0;
    PyObject *data = PyObject_GetAttr(msg, s_data);
    if (data == NULL) return -1;
    Py_buffer view;
    if (PyObject_GetBuffer(data, &view, PyBUF_SIMPLE) < 0) {
        PyErr_Clear();
        Py_DECREF(data);
        return 0;
    }
    int ok = view.len <= 8;
    if (ok) {
        f->arb = (uint32_t)a;
        f->flags = ext ? 1 : 0;
        f->length = (uint8_t)view.len;
        memset(f->data, 0, sizeof f->data);
        memcpy(f->data, view.buf, view.len);
    }
    PyBuffer_Release(&view);
    Py_DECREF(data);
    return ok;
}

/* publish(msgs, bell_fds, gen, own_bell_fd) -> None | int code | (bell_full, stale indices)
 *
 * Writes all frames in consecutive slots under the channel lock with one timestamp, then
 * sends one byte to every doorbell in bell_fds (and own_bell_fd if >= 0). Codes: see PUB_*.
 */
static PyObject *Ring_publish(RingObject *self, PyObject *args) {
    PyObject *msgs, *bells;
    unsigned long long gen;
    int own_fd;
    if (!PyArg_ParseTuple(args, "OO!Ki", &msgs, &PyTuple_Type, &bells, &gen, &own_fd)) return NULL;
    if (!ring_usable(self)) return NULL;
    PyObject *seq = PySequence_Fast(msgs, "msgs must be a sequence");
    if (seq == NULL) return NULL;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(seq);
    Frame local[16];
    Frame *frames = n <= 16 ? local : PyMem_Malloc(n * sizeof(Frame));
    if (frames == NULL) {
        Py_DECREF(seq);
        return PyErr_NoMemory();
    }
    PyObject *result = NULL;
    for (Py_ssize_t k = 0; k < n; k++) {
        int rc = frame_of(PySequence_Fast_GET_ITEM(seq, k), &frames[k]);
        if (rc < 0) goto done;
        if (rc == 0) {
            result = PyLong_FromLong(PUB_PYTHON);
            goto done;
        }
    }
    if (n == 0) {
        result = Py_NewRef(Py_None);
        goto done;
    }
    if (flock(self->lock_fd, LOCK_EX | LOCK_NB) < 0) {
        if (errno == EWOULDBLOCK || errno == EINTR) {
            result = PyLong_FromLong(PUB_LOCKED);
        } else {
            PyErr_SetFromErrno(PyExc_OSError);
        }
        goto done;
    }
    uint8_t *base = ring_base(self);
    uint64_t cur_gen;
    memcpy(&cur_gen, base + GEN_OFF, 8);
    if (cur_gen != gen) {
        flock(self->lock_fd, LOCK_UN);
        result = PyLong_FromLong(PUB_RESCAN);
        goto done;
    }
    uint64_t head;
    double last;
    memcpy(&head, base + HEAD_OFF, 8);
    memcpy(&last, base + LAST_TS_OFF, 8);
    struct timespec now;
    clock_gettime(CLOCK_REALTIME, &now);
    double ts = (double)now.tv_sec + (double)now.tv_nsec * 1e-9;
    if (last - CLOCK_STEP_S < ts && ts < last) ts = last; /* wall clock stepped back a little */
    for (Py_ssize_t k = 0; k < n; k++) {
        uint8_t *slot = base + HEADER_SIZE + ((head + k) % self->nslots) * SLOT_SIZE;
        uint64_t s = head + k;
        memcpy(slot, &s, 8);
        memcpy(slot + 8, &ts, 8);
        memcpy(slot + 16, &self->member_id, 4);
        memcpy(slot + 20, &frames[k].arb, 4);
        slot[24] = frames[k].flags;
        slot[25] = frames[k].length;
        slot[26] = frames[k].length;
        memset(slot + 27, 0, 5);
        memcpy(slot + DATA_OFFSET, frames[k].data, 8);
        memset(slot + DATA_OFFSET + 8, 0, 56);
    }
    memcpy(base + LAST_TS_OFF, &ts, 8);
    __atomic_store_n((uint64_t *)(base + HEAD_OFF), head + n, __ATOMIC_RELEASE);
    flock(self->lock_fd, LOCK_UN);

    long bell_full = 0;
    PyObject *stale = NULL;
    Py_ssize_t nb = PyTuple_GET_SIZE(bells);
    for (Py_ssize_t k = 0; k < nb; k++) {
        int bfd = (int)PyLong_AsLong(PyTuple_GET_ITEM(bells, k));
        if (bfd == -1 && PyErr_Occurred()) goto done;
        if (send(bfd, "\x01", 1, MSG_DONTWAIT) >= 0) continue;
        if (errno == EAGAIN || errno == EWOULDBLOCK) {
            bell_full++; /* its queue is full: wake-ups are pending already */
            continue;
        }
        /* ECONNREFUSED and the like: the member died or left */
        if (stale == NULL && (stale = PyList_New(0)) == NULL) goto done;
        PyObject *idx = PyLong_FromSsize_t(k);
        if (idx == NULL || PyList_Append(stale, idx) < 0) {
            Py_XDECREF(idx);
            Py_DECREF(stale);
            goto done;
        }
        Py_DECREF(idx);
    }
    if (own_fd >= 0) send(own_fd, "\x01", 1, MSG_DONTWAIT);
    if (bell_full == 0 && stale == NULL) {
        result = Py_NewRef(Py_None);
    } else {
        if (stale == NULL) stale = PyList_New(0);
        result = stale ? Py_BuildValue("(lN)", bell_full, stale) : NULL;
    }
done:
    if (frames != local) PyMem_Free(frames);
    Py_DECREF(seq);
    return result;
}

/* ------------------------------------------------------------------------------ the rest */

static PyObject *Ring_set_filters(RingObject *self, PyObject *arg) {
    int n = 0;
    struct Filter *fv = NULL;
    if (arg != Py_None) {
        PyObject *seq = PySequence_Fast(arg, "filters must be a sequence");
        if (seq == NULL) return NULL;
        n = (int)PySequence_Fast_GET_SIZE(seq);
        fv = PyMem_Calloc(n ? n : 1, sizeof(struct Filter));
        if (fv == NULL) {
            Py_DECREF(seq);
            return PyErr_NoMemory();
        }
        for (int k = 0; k < n; k++) {
            PyObject *item = PySequence_Fast_GET_ITEM(seq, k), *want;
            unsigned long id, mask;
            if (!PyArg_ParseTuple(item, "kkO", &id, &mask, &want)) {
                PyMem_Free(fv);
                Py_DECREF(seq);
                return NULL;
            }
            fv[k].id = (uint32_t)id;
            fv[k].mask = (uint32_t)mask;
            fv[k].ext = want == Py_None ? -1 : PyObject_IsTrue(want);
        }
        Py_DECREF(seq);
    }
    PyMem_Free(self->fv);
    self->fv = fv;
    self->nfilters = n; /* an empty list accepts everything, as in vbus.py */
    Py_INCREF(arg);
    Py_XSETREF(self->filters, arg);
    Py_RETURN_NONE;
}

static PyObject *Ring_close(RingObject *self, PyObject *unused) {
    self->closing = 1;
    if (!self->busy) release_view(self);
    Py_RETURN_NONE;
}

static PyMethodDef Ring_methods[] = {
    {"read", (PyCFunction)Ring_read, METH_NOARGS, "Next frame for this member, or None."},
    {"recv", (PyCFunction)(void (*)(void))Ring_recv, METH_FASTCALL,
     "recv(timeout=None): next frame, or None after timeout s (None: forever)."},
    {"publish", (PyCFunction)Ring_publish, METH_VARARGS,
     "publish(msgs, bell_fds, gen, own_bell_fd) -> None | code | (bell_full, stale)."},
    {"set_filters", (PyCFunction)Ring_set_filters, METH_O,
     "set_filters(None | [(can_id, mask, extended or None), ...])."},
    {"close", (PyCFunction)Ring_close, METH_NOARGS, "Release the mapping (deferred while waiting)."},
    {NULL},
};

static PyMemberDef Ring_members[] = {
    {"next", T_ULONGLONG, offsetof(RingObject, next), 0, "ring sequence of the next frame to read"},
    {"overrun", T_ULONGLONG, offsetof(RingObject, overrun), 0, "frames lost to being overtaken"},
    {"receive_own", T_INT, offsetof(RingObject, receive_own), 0, "deliver this member's frames"},
    {"spin_s", T_DOUBLE, offsetof(RingObject, spin_s), 0, "poll before sleeping in recv [s]"},
    {"spin_skip", T_INT, offsetof(RingObject, spin_skip), READONLY,
     "waits left without spinning (after SPIN_FAILS_MAX empty spins in a row)"},
    {NULL},
};

static PyTypeObject RingType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "rig.bus._ring.Ring",
    .tp_basicsize = sizeof(RingObject),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Native reader/writer of one rigvbus ring (see rig/bus/vbus.py).",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Ring_init,
    .tp_dealloc = (destructor)Ring_dealloc,
    .tp_methods = Ring_methods,
    .tp_members = Ring_members,
};

static struct PyModuleDef ringmodule = {PyModuleDef_HEAD_INIT, "_ring",
                                        "rigvbus native fast path.", -1, NULL};

PyMODINIT_FUNC PyInit__ring(void) {
    if (PyType_Ready(&RingType) < 0) return NULL;
    empty_tuple = PyTuple_New(0);
#define INTERN(v, s) if ((v = PyUnicode_InternFromString(s)) == NULL) return NULL
    INTERN(s_timestamp, "timestamp");
    INTERN(s_arbitration_id, "arbitration_id");
    INTERN(s_is_extended_id, "is_extended_id");
    INTERN(s_is_remote_frame, "is_remote_frame");
    INTERN(s_is_error_frame, "is_error_frame");
    INTERN(s_channel, "channel");
    INTERN(s_dlc, "dlc");
    INTERN(s_data, "data");
    INTERN(s_is_fd, "is_fd");
    INTERN(s_is_rx, "is_rx");
    INTERN(s_bitrate_switch, "bitrate_switch");
    INTERN(s_error_state_indicator, "error_state_indicator");
    PyObject *m = PyModule_Create(&ringmodule);
    if (m == NULL) return NULL;
    Py_INCREF(&RingType);
    if (PyModule_AddObject(m, "Ring", (PyObject *)&RingType) < 0) return NULL;
    PyModule_AddIntConstant(m, "PUB_PYTHON", PUB_PYTHON);
    PyModule_AddIntConstant(m, "PUB_LOCKED", PUB_LOCKED);
    PyModule_AddIntConstant(m, "PUB_RESCAN", PUB_RESCAN);
    return m;
}
