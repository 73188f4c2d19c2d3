// Threads of one process, each streaming over its own part of a buffer in stages separated
// by a spin barrier, as a grainbreak step's per-particle stages do but sharing no data: what
// the two vCPUs give a step that exchanges nothing (docs/performance.md, section 1-2).
//   cc -O2 -march=native -pthread scripts/stream_barrier.c -o /tmp/stream_barrier
//   /tmp/stream_barrier THREADS MB STAGE_KB ITERS FIRST_TOUCH   # e.g. 1 6 1400 2000 1, then 2 6 1400 2000 1
// MB: the whole buffer (6: about a 10,000-grain step's data); STAGE_KB: the data of one stage,
// all threads together (1400: the first half kick of 10,000 grains); FIRST_TOUCH: 0 = the main
// thread zeroes the buffer, 1 = each thread its own part. Prints the time per stage.
#define _GNU_SOURCE
#include <pthread.h>
#include <sched.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
static int T; static size_t N, S; static long ITERS; static double *buf; static int FT;
static _Alignas(128) atomic_long bar_count; static _Alignas(128) atomic_long bar_gen;
static void barrier(void) {
  long g = atomic_load(&bar_gen);
  if (atomic_fetch_add(&bar_count, 1) == T - 1) { atomic_store(&bar_count, 0); atomic_store(&bar_gen, g + 1); }
  else while (atomic_load(&bar_gen) == g) __builtin_ia32_pause();
}
static void pin(int c){cpu_set_t s;CPU_ZERO(&s);CPU_SET(c,&s);pthread_setaffinity_np(pthread_self(),sizeof s,&s);}
static double now(){struct timespec t;clock_gettime(CLOCK_MONOTONIC,&t);return t.tv_sec+1e-9*t.tv_nsec;}
static double tsum[2];
static void *work(void *a){
  int me=(int)(long)a; pin(me);
  size_t per=N/T, lo=me*per, hi=lo+per;
  if (FT==1) memset(buf+lo,0,per*sizeof(double));
  barrier();
  double t0=now();
  size_t stage=S; // doubles per stage per thread
  for(long it=0;it<ITERS;it++){
    for(size_t off=lo; off<hi; off+=stage){
      size_t e=off+stage<hi?off+stage:hi;
      for(size_t k=off;k<e;k++) buf[k]=buf[k]*0.999999+1e-9;
      barrier();
    }
  }
  tsum[me]=now()-t0; return 0;
}
int main(int c,char**v){
  T=atoi(v[1]); N=(size_t)atof(v[2])*1e6/8; S=(size_t)atof(v[3])*1024/8/ T; ITERS=atol(v[4]); FT=atoi(v[5]);
  buf=aligned_alloc(4096,N*8); if(FT==0) memset(buf,0,N*8);
  pthread_t th[2];
  for(int i=1;i<T;i++) pthread_create(&th[i],0,work,(void*)(long)i);
  work(0);
  for(int i=1;i<T;i++) pthread_join(th[i],0);
  printf("T=%d MB=%s stageKB=%s ft=%d: %.3f s, per stage %.2f us\n",T,v[2],v[3],FT,tsum[0], tsum[0]/ITERS/((N/T+S-1)/S)*1e6);
}
