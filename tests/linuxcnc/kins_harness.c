/* Kinematics-only harness for a LinuxCNC kinematics module (genhexkins.so, or a component built by
 * halcompile): the module is dlopen'ed with the few HAL/RTAPI functions it uses provided here, its
 * start-up function is called, and commands read from stdin drive it, one per line:
 *   setp NAME VALUE                set a pin (float, u32, s32 or bit)
 *   getp NAME                      print a pin's value
 *   ik x y z a b c                 print the 6 joints of kinematicsInverse
 *   fk j0 .. j5 x y z a b c        kinematicsForward from joints j with the seed pose x..c:
 *                                  print its return code and the pose
 * Numbers are printed with 17 significant digits. Build: cc -rdynamic -o kins_harness kins_harness.c -ldl
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef struct { double x, y, z, a, b, c, u, v, w; } Pose; /* LinuxCNC's EmcPose */
enum kind { FLOAT, U32, S32, BIT };
static struct { char name[128]; enum kind kind; void *data; } pins[512];
static int npins;

static void *new_pin(const char *name, enum kind kind, void **ptr)
{
    if (npins == 512) { fprintf(stderr, "too many pins\n"); exit(2); }
    void *data = calloc(1, 8);
    snprintf(pins[npins].name, sizeof pins[npins].name, "%s", name);
    pins[npins].kind = kind;
    pins[npins++].data = data;
    *ptr = data;
    return data;
}

#define PIN_NEWF(fn, kind)                                                      \
    int fn(int dir, void **ptr, int comp_id, const char *fmt, ...)             \
    {                                                                           \
        char name[128];                                                         \
        va_list ap;                                                             \
        va_start(ap, fmt);                                                      \
        vsnprintf(name, sizeof name, fmt, ap);                                  \
        va_end(ap);                                                             \
        (void)dir; (void)comp_id;                                               \
        new_pin(name, kind, ptr);                                               \
        return 0;                                                               \
    }
PIN_NEWF(hal_pin_float_newf, FLOAT)
PIN_NEWF(hal_pin_u32_newf, U32)
PIN_NEWF(hal_pin_s32_newf, S32)
PIN_NEWF(hal_pin_bit_newf, BIT)
int hal_pin_bit_new(const char *name, int dir, void **ptr, int comp_id) { (void)dir; (void)comp_id; new_pin(name, BIT, ptr); return 0; }
int hal_pin_s32_new(const char *name, int dir, void **ptr, int comp_id) { (void)dir; (void)comp_id; new_pin(name, S32, ptr); return 0; }
int hal_pin_float_new(const char *name, int dir, void **ptr, int comp_id) { (void)dir; (void)comp_id; new_pin(name, FLOAT, ptr); return 0; }
int hal_init(const char *name) { (void)name; return 1; }
int hal_ready(int comp_id) { (void)comp_id; return 0; }
int hal_exit(int comp_id) { (void)comp_id; return 0; }
void *hal_malloc(long size) { return calloc(1, (size_t)size); }
void rtapi_print(const char *fmt, ...) { va_list ap; va_start(ap, fmt); vfprintf(stderr, fmt, ap); va_end(ap); }
void rtapi_print_msg(int level, const char *fmt, ...) { va_list ap; (void)level; va_start(ap, fmt); vfprintf(stderr, fmt, ap); va_end(ap); }
int rtapi_snprintf(char *buf, unsigned long size, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    int n = vsnprintf(buf, size, fmt, ap);
    va_end(ap);
    return n;
}

static int find(const char *name)
{
    for (int i = 0; i < npins; i++)
        if (strcmp(pins[i].name, name) == 0) return i;
    fprintf(stderr, "no pin %s\n", name);
    exit(3);
}

int main(int argc, char **argv)
{
    if (argc != 2) { fprintf(stderr, "usage: %s MODULE.so\n", argv[0]); return 2; }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_GLOBAL);
    if (!lib) { fprintf(stderr, "%s\n", dlerror()); return 2; }
    int (*app_main)(void) = (int (*)(void))dlsym(lib, "rtapi_app_main");
    int (*inverse)(const Pose *, double *, const unsigned long *, unsigned long *) =
        (int (*)(const Pose *, double *, const unsigned long *, unsigned long *))dlsym(lib, "kinematicsInverse");
    int (*forward)(const double *, Pose *, const unsigned long *, unsigned long *) =
        (int (*)(const double *, Pose *, const unsigned long *, unsigned long *))dlsym(lib, "kinematicsForward");
    if (!app_main || !inverse || !forward) { fprintf(stderr, "missing symbols\n"); return 2; }
    if (app_main() != 0) { fprintf(stderr, "rtapi_app_main failed\n"); return 2; }
    char line[4096], cmd[16], name[128];
    while (fgets(line, sizeof line, stdin)) {
        unsigned long fflags = 0, iflags = 0;
        if (sscanf(line, "%15s", cmd) != 1) continue;
        if (strcmp(cmd, "setp") == 0) {
            double v;
            if (sscanf(line, "%*s %127s %lf", name, &v) != 2) { fprintf(stderr, "bad: %s", line); return 4; }
            int i = find(name);
            switch (pins[i].kind) {
            case FLOAT: *(double *)pins[i].data = v; break;
            case U32: *(unsigned *)pins[i].data = (unsigned)v; break;
            case S32: *(int *)pins[i].data = (int)v; break;
            case BIT: *(bool *)pins[i].data = v != 0; break;
            }
        } else if (strcmp(cmd, "getp") == 0) {
            if (sscanf(line, "%*s %127s", name) != 1) return 4;
            int i = find(name);
            switch (pins[i].kind) {
            case FLOAT: printf("%.17g\n", *(double *)pins[i].data); break;
            case U32: printf("%u\n", *(unsigned *)pins[i].data); break;
            case S32: printf("%d\n", *(int *)pins[i].data); break;
            case BIT: printf("%d\n", (int)*(bool *)pins[i].data); break;
            }
        } else if (strcmp(cmd, "ik") == 0) {
            Pose p = {0};
            double j[16];
            if (sscanf(line, "%*s %lf %lf %lf %lf %lf %lf", &p.x, &p.y, &p.z, &p.a, &p.b, &p.c) != 6) return 4;
            int r = inverse(&p, j, &iflags, &fflags);
            printf("%d", r);
            for (int i = 0; i < 6; i++) printf(" %.17g", j[i]);
            printf("\n");
        } else if (strcmp(cmd, "fk") == 0) {
            Pose p = {0};
            double j[16] = {0};
            if (sscanf(line, "%*s %lf %lf %lf %lf %lf %lf %lf %lf %lf %lf %lf %lf", &j[0], &j[1], &j[2], &j[3], &j[4],
                       &j[5], &p.x, &p.y, &p.z, &p.a, &p.b, &p.c) != 12) return 4;
            int r = forward(j, &p, &fflags, &iflags);
            printf("%d %.17g %.17g %.17g %.17g %.17g %.17g\n", r, p.x, p.y, p.z, p.a, p.b, p.c);
        } else {
            fprintf(stderr, "unknown command: %s", line);
            return 4;
        }
        fflush(stdout);
    }
    return 0;
}
