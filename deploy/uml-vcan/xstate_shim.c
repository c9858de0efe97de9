/*
 * LD_PRELOAD shim that lets Debian's linux.uml (6.1) run on CPUs with a large XSAVE area.
 *
 * UML saves and restores its guest processes' FPU state with PTRACE_GETREGSET /
 * PTRACE_SETREGSET(NT_X86_XSTATE) into a buffer sized when it was built. On a CPU whose
 * enabled XSAVE features need more (AMX tiles: about 11 KiB), the host kernel refuses the
 * short buffer with EFAULT and UML dies at boot with "ptrace set fp regs failed, errno 14".
 * This shim hands the kernel a full-size shadow buffer per caller buffer and copies the part
 * UML knows about in and out. Calls with a large enough buffer pass straight through, so it
 * is harmless on CPUs that do not need it. Build: cc -shared -fPIC -O2 -o xstate_shim.so
 * xstate_shim.c -ldl -lpthread
 */
#define _GNU_SOURCE
#include <cpuid.h>
#include <dlfcn.h>
#include <elf.h>
#include <errno.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ptrace.h>
#include <sys/types.h>
#include <sys/uio.h>

#ifndef NT_X86_XSTATE
#define NT_X86_XSTATE 0x202
#endif

typedef long (*ptrace_fn)(enum __ptrace_request, ...);

struct shadow { void *key; unsigned char *buf; struct shadow *next; };
static struct shadow *shadows[1024];
static pthread_mutex_t lock = PTHREAD_MUTEX_INITIALIZER;
static size_t full_size;

static size_t xsave_size(void)
{
    unsigned a, b, c, d;
    if (!full_size) {
        __cpuid_count(0xD, 0, a, b, c, d);
        full_size = b; /* the XSAVE area of every feature enabled in XCR0 */
    }
    return full_size;
}

static unsigned char *shadow_of(void *key)
{
    size_t h = ((uintptr_t)key >> 4) % 1024;
    struct shadow *s;
    for (s = shadows[h]; s; s = s->next)
        if (s->key == key)
            return s->buf;
    s = calloc(1, sizeof *s);
    s->key = key;
    s->buf = aligned_alloc(64, (xsave_size() + 63) / 64 * 64);
    memset(s->buf, 0, xsave_size());
    s->next = shadows[h];
    shadows[h] = s;
    return s->buf;
}

long ptrace(enum __ptrace_request request, ...)
{
    static ptrace_fn real;
    va_list ap;
    pid_t pid;
    void *addr, *data;
    va_start(ap, request);
    pid = va_arg(ap, pid_t);
    addr = va_arg(ap, void *);
    data = va_arg(ap, void *);
    va_end(ap);
    if (!real)
        real = (ptrace_fn)dlsym(RTLD_NEXT, "ptrace");
    if ((request == PTRACE_GETREGSET || request == PTRACE_SETREGSET) && (uintptr_t)addr == NT_X86_XSTATE) {
        struct iovec *iov = data, full;
        size_t size = xsave_size(), len = iov->iov_len;
        long rc;
        unsigned char *shadow;
        if (len >= size)
            return real(request, pid, addr, data);
        pthread_mutex_lock(&lock);
        shadow = shadow_of(iov->iov_base);
        full.iov_base = shadow;
        full.iov_len = size;
        if (request == PTRACE_GETREGSET) {
            rc = real(PTRACE_GETREGSET, pid, addr, &full);
            if (rc == 0) {
                memcpy(iov->iov_base, shadow, len < full.iov_len ? len : full.iov_len);
                iov->iov_len = len < full.iov_len ? len : full.iov_len;
            }
        } else {
            /* the caller's bytes (legacy area, header, AVX) over the rest of this task's state */
            memcpy(shadow, iov->iov_base, len);
            rc = real(PTRACE_SETREGSET, pid, addr, &full);
        }
        pthread_mutex_unlock(&lock);
        return rc;
    }
    return real(request, pid, addr, data);
}
