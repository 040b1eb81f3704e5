#include <immintrin.h>
#include <stdio.h>
#include <stdint.h>
#include <time.h>
static double now(){struct timespec t;clock_gettime(CLOCK_MONOTONIC,&t);return t.tv_sec+t.tv_nsec*1e-9;}
#define P 128
int32_t A[6*P]; int16_t B[16*2*P*32] __attribute__((aligned(64)));
#define TILE(MR,NH) __attribute__((noinline)) void tile_##MR##_##NH(const int32_t* a, const int16_t* b, int32_t* out){ \
  __m256i acc[MR][NH]; \
  _Pragma("GCC unroll 8") for(int r=0;r<MR;r++) _Pragma("GCC unroll 8") for(int h=0;h<NH;h++) acc[r][h]=_mm256_setzero_si256(); \
  for(int t=0;t<P;t++){ __m256i v[NH]; \
    _Pragma("GCC unroll 8") for(int h=0;h<NH;h++) v[h]=_mm256_loadu_si256((const __m256i*)(b+t*16*NH+16*h)); \
    _Pragma("GCC unroll 8") for(int r=0;r<MR;r++){ __m256i av=_mm256_set1_epi32(a[r*P+t]); \
      _Pragma("GCC unroll 8") for(int h=0;h<NH;h++) acc[r][h]=_mm256_add_epi32(acc[r][h],_mm256_madd_epi16(av,v[h])); } } \
  for(int r=0;r<MR;r++) for(int h=0;h<NH;h++) _mm256_storeu_si256((__m256i*)(out+r*8*NH+8*h),acc[r][h]); }
TILE(6,2) TILE(4,3) TILE(3,4) TILE(2,6)
#define RUN(MR,NH) { long N=200000; long s=0; int32_t out[96]; double t=now(); \
  for(long n=0;n<N;n++){ tile_##MR##_##NH(A, B+(n%8)*2*P*16, out); s+=out[5]; } double dt=now()-t; \
  printf(#MR "x" #NH ": %.1f G MAC/s %ld\n", (double)N*MR*8*NH*2*P/dt/1e9, s); }
int main(){
  for(int i=0;i<6*P;i++)A[i]=i*7; for(int i=0;i<16*2*P*32;i++)B[i]=i%13;
  RUN(6,2) RUN(4,3) RUN(3,4) RUN(2,6)
}
