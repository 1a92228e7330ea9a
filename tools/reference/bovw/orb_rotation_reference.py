"""OpenCV reference for the 30-degree rotation test in crates/loopd-bovw/tests/orb.rs.

Same image, same warp (bilinear rotation about the centre), same repeatability rule (same octave,
within 2 px x 1.2^octave, mapped point inside the central disc of radius 0.45 H and 40 px from the
border) and the same mutual-Hamming matching (crossCheck, distance <= 64, good within 3 px x 1.2^octave).
Printed with opencv-python 5.1.0: repeatability 0.372 (145 points), matches 231, good 220.

    ~/.venvs/loopd-ref/bin/python tools/reference/bovw/orb_rotation_reference.py
"""
import os
import cv2, numpy as np
SHARED = os.environ.get("LOOPD_SHARED", "/work/shared")
img=cv2.imread(SHARED+'/data/gardens_point_walking/day_left/Image120.jpg')
g=cv2.cvtColor(img,cv2.COLOR_BGR2GRAY)
h,w=g.shape
cx,cy=(w-1)/2,(h-1)/2
th=np.deg2rad(30); c,s=np.cos(th),np.sin(th)
# out(p) = in(c + R(-θ)(p-c)) : point p_in lands at c + R(θ)(p_in - c)
M=np.array([[c,-s,cx-c*cx+s*cy],[s,c,cy-s*cx-c*cy]])
r=cv2.warpAffine(g,M,(w,h),flags=cv2.INTER_LINEAR,borderMode=cv2.BORDER_CONSTANT,borderValue=0)
orb=cv2.ORB_create()
ka,da=orb.detectAndCompute(g,None); kb,db=orb.detectAndCompute(r,None)
cons=0;hit=0
for k in ka:
    x,y=k.pt
    if np.hypot(x-cx,y-cy)>0.45*h: continue
    u=cx+c*(x-cx)-s*(y-cy); v=cy+s*(x-cx)+c*(y-cy)
    if u<40 or v<40 or u>w-40 or v>h-40: continue
    cons+=1
    sc=1.2**k.octave
    d=min([np.hypot(q.pt[0]-u,q.pt[1]-v) for q in kb if q.octave==k.octave]+[1e9])
    if d<=2.0*sc: hit+=1
print('opencv 30deg repeatability',hit/cons,cons)
bf=cv2.BFMatcher(cv2.NORM_HAMMING,crossCheck=True)
m=[x for x in bf.match(da,db) if x.distance<=64]
good=0
for x in m:
    k=ka[x.queryIdx];q=kb[x.trainIdx]
    X,Y=k.pt;u=cx+c*(X-cx)-s*(Y-cy); v=cy+s*(X-cx)+c*(Y-cy)
    if np.hypot(u-q.pt[0],v-q.pt[1])<=3*1.2**k.octave: good+=1
print('matches',len(m),'good',good)
