# @@BANNER@@
# Builds libfuruta.a, libfuruta.so and furuta_sim. C99; IDAS needs Debian's libsundials-dev.
CC      ?= gcc
# -flto lets gcc inline the CasADi functions into the friendly wrappers and their callers
# (about 40 % fewer instructions per furuta_fd call); fat objects keep libfuruta.a usable
# by linkers without LTO. -fno-semantic-interposition: the library's own calls (the integrators'
# furuta_fd_pre, furuta_finite_state) bind inside it and inline, instead of going through the PLT
# of libfuruta.so.
CFLAGS  ?= -O2 -flto -ffat-lto-objects -fno-semantic-interposition
# the strict flags apply whatever CFLAGS the caller passes (make CFLAGS=-O3 keeps them)
STRICT  = -std=c99 -Wall -Wextra -Werror -pedantic@@STRICT_EXTRA@@ -fPIC
LDLIBS_IDAS = @@IDAS_LIBS@@
OBJS    = @@OBJECTS@@
# make WITH_IDAS=0: no SUNDIALS, libm only (furuta_sim offers dopri and rk4). Code that includes
# furuta.h and links this library must then be compiled with -DFURUTA_HAVE_IDAS=0 too.
WITH_IDAS ?= @@WITH_IDAS@@
ifeq ($(WITH_IDAS),0)
OBJS    := $(filter-out furuta_idas.o,$(OBJS))
LDLIBS_IDAS =
STRICT  += -DFURUTA_HAVE_IDAS=0
endif

.PHONY: all clean
all: libfuruta.a libfuruta.so furuta_sim

%.o: %.c @@HEADERS@@
	$(CC) $(CFLAGS) $(STRICT) -c $< -o $@

libfuruta.a: $(OBJS)
	ar rcs $@ $^

libfuruta.so: $(OBJS)
	$(CC) $(CFLAGS) -shared -o $@ $^ $(LDLIBS_IDAS) -lm

furuta_sim: furuta_sim.o libfuruta.a
	$(CC) $(CFLAGS) -o $@ furuta_sim.o libfuruta.a $(LDLIBS_IDAS) -lm

# make furuta_sim_nmpc: furuta_sim with --controller nmpc, from the NMPC's files that
# furutagen codegen --nmpc adds (furuta_nmpc.[ch], CasADi's furuta_nmpc_solver.[ch])
furuta_nmpc_solver.o: furuta_nmpc_solver.c furuta_nmpc_solver.h
	$(CC) $(CFLAGS) -std=c99 -fPIC -c $< -o $@

furuta_nmpc.o: furuta_nmpc.c furuta_nmpc.h furuta_nmpc_solver.h
	$(CC) $(CFLAGS) $(STRICT) -c $< -o $@

furuta_sim_nmpc: furuta_sim.c furuta_nmpc.o furuta_nmpc_solver.o libfuruta.a
	$(CC) $(CFLAGS) $(STRICT) -DFURUTA_WITH_NMPC=1 -o $@ furuta_sim.c furuta_nmpc.o furuta_nmpc_solver.o \
	    libfuruta.a $(LDLIBS_IDAS) -lm

clean:
	rm -f *.o libfuruta.a libfuruta.so furuta_sim furuta_sim_nmpc
