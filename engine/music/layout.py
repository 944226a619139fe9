"""The layout of the paper's 419-d music features: widths, slices and the analysis rate.

One source for the music width (models, file readers and the live path use MUSIC_DIM)
and for the audio rate the features are computed at. No heavy imports.
"""

SAMPLE_RATE = 24000  # Hz; a multiple of 24, 25, 30 and 60 fps, so one hop is one motion frame

N_MFCC = 20
N_CHROMA = 12
TEMPOGRAM_FRAMES = 384
MUSIC_DIM = N_MFCC + N_CHROMA + 1 + 1 + TEMPOGRAM_FRAMES + 1  # 419 features per motion frame

MFCC = slice(0, N_MFCC)
CHROMA = slice(N_MFCC, N_MFCC + N_CHROMA)
ONSET_STRENGTH = CHROMA.stop
ONSET_PEAK = ONSET_STRENGTH + 1
TEMPOGRAM = slice(ONSET_PEAK + 1, ONSET_PEAK + 1 + TEMPOGRAM_FRAMES)
BEAT = TEMPOGRAM.stop
