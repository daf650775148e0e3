/* Load a native FMU binary and instantiate it once, with no resource location.
 *
 *   loader BINARY FMI_VERSION(2|3) TOKEN
 *
 * Run by hinf-cosim validate with a clean environment (no libpython anywhere)
 * to prove that the binary needs nothing but libc and libm.  Prints "OK" and
 * exits 0, or prints what failed and exits 1.
 */
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef void (*Logger)(void *, const char *, int, const char *, const char *, ...);
typedef struct {
    Logger logger;
    void *(*allocate)(size_t, size_t);
    void (*release)(void *);
    void *step_finished;
    void *env;
} Callbacks2;
typedef void *(*Instantiate2)(const char *, int, const char *, const char *, const Callbacks2 *, int, int);
typedef void *(*Instantiate3)(const char *, const char *, const char *, int, int, int, int, const unsigned *, size_t,
                              void *, void *, void *);
typedef void (*FreeInstance)(void *);

static void logger(void *env, const char *name, int status, const char *category, const char *message, ...) {
    (void)env;
    (void)name;
    (void)category;
    fprintf(stderr, "status %d: %s\n", status, message);
}

int main(int argc, char **argv) {
    void *lib, *inst = NULL;
    FreeInstance release;
    if (argc != 4) return 2;
    lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) {
        printf("dlopen failed: %s\n", dlerror());
        return 1;
    }
    if (strcmp(argv[2], "2") == 0) {
        static const Callbacks2 cb = {logger, calloc, free, NULL, NULL};
        Instantiate2 f;
        *(void **)&f = dlsym(lib, "fmi2Instantiate");
        *(void **)&release = dlsym(lib, "fmi2FreeInstance");
        if (f == NULL || release == NULL) {
            printf("fmi2Instantiate or fmi2FreeInstance missing\n");
            return 1;
        }
        inst = f("validate", 1, argv[3], NULL, &cb, 0, 0);
    } else {
        Instantiate3 f;
        *(void **)&f = dlsym(lib, "fmi3InstantiateCoSimulation");
        *(void **)&release = dlsym(lib, "fmi3FreeInstance");
        if (f == NULL || release == NULL) {
            printf("fmi3InstantiateCoSimulation or fmi3FreeInstance missing\n");
            return 1;
        }
        inst = f("validate", argv[3], NULL, 0, 0, 0, 0, NULL, 0, NULL, NULL, NULL);
    }
    if (inst == NULL) {
        printf("instantiation with a NULL resource location returned NULL\n");
        return 1;
    }
    release(inst);
    printf("OK\n");
    return 0;
}
