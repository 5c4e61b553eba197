/* Peak resident memory of a command: `maxrss CMD ARGS...` prints the child's ru_maxrss (KiB).
   A small parent matters: a child forked from Python inherits Python's resident pages until it
   execs, and Linux counts them in the child's peak. */
#define _DEFAULT_SOURCE
#include <fcntl.h>
#include <stdio.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

int main(int argc, char **argv) {
    struct rusage ru;
    int status;
    pid_t pid;
    if (argc < 2) return 2;
    pid = fork();
    if (pid == 0) {
        int devnull = open("/dev/null", O_WRONLY);
        dup2(devnull, 1);
        dup2(devnull, 2);
        execv(argv[1], argv + 1);
        _exit(127);
    }
    if (pid < 0 || wait4(pid, &status, 0, &ru) < 0) return 1;
    printf("%ld\n", ru.ru_maxrss);
    return WIFEXITED(status) ? WEXITSTATUS(status) : 1;
}
