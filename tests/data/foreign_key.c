/* The foreign board's seed/key library (tests/data/foreign.a2l): the CANape convention.
   key[i] = (seed[i] ^ 0xA5) + 7 * privilege + i, as many bytes as the seed, and 0x3C last.
   Returns 1 when the key buffer is too small, 2 for an unknown privilege. */
#if defined(_WIN32)
#define EXPORT __declspec(dllexport)
#else
#define EXPORT __attribute__((visibility("default")))
#endif

EXPORT unsigned int XCP_ComputeKeyFromSeed(unsigned char privilege, unsigned char seed_len,
                                           const unsigned char *seed, unsigned char *key_len,
                                           unsigned char *key)
{
    unsigned int i;
    if (privilege != 0x01 && privilege != 0x10)      /* CAL/PAG, PGM */
        return 2;
    if (*key_len < (unsigned int)seed_len + 1)
        return 1;
    for (i = 0; i < seed_len; i++)
        key[i] = (unsigned char)((seed[i] ^ 0xA5) + 7 * privilege + i);
    key[seed_len] = 0x3C;
    *key_len = (unsigned char)(seed_len + 1);
    return 0;
}
