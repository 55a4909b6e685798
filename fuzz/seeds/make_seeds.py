# Writes one hand-encoded CDR message of each ROS 2 type the dump reader knows
# (little-endian, as rmw writes them), the fuzzer's seeds: python3 make_seeds.py
import struct
class W:
    def __init__(s): s.b=bytearray()
    def al(s,n):
        while len(s.b)%n: s.b.append(0)
    def u32(s,v): s.al(4); s.b+=struct.pack('<I',v)
    def i32(s,v): s.al(4); s.b+=struct.pack('<i',v)
    def u8(s,v): s.b.append(v)
    def f64(s,v): s.al(8); s.b+=struct.pack('<d',v)
    def string(s,t):
        t=t.encode(); s.u32(len(t)+1); s.b+=t+b'\0'
    def f64seq(s,vs):
        s.u32(len(vs))
        for v in vs: s.f64(v)
    def header(s,sec,ns,fid): s.i32(sec); s.u32(ns); s.string(fid)
    def out(s):
        s.al(4); return b'\x00\x01\x00\x00'+bytes(s.b)
w=W(); w.string('{"trial":0}'); open('string','wb').write(w.out())
w=W(); w.header(1,2,'base'); w.u32(7)
for j in range(7): w.string(f'joint_{j+1}')
w.f64seq([0.1*j for j in range(7)]); w.f64seq([]); w.f64seq([1.0*j for j in range(7)]); open('joint_state','wb').write(w.out())
w=W(); w.header(3,4,'cam'); w.u32(2); w.u32(2); w.string('rgb8'); w.u8(0); w.u32(6); w.u32(12); w.b+=bytes(range(12)); open('image_rgb','wb').write(w.out())
w=W(); w.header(3,4,'cam'); w.u32(2); w.u32(2); w.string('16UC1'); w.u8(0); w.u32(4); w.u32(8); w.b+=bytes([0,1,2,3,4,5,6,7]); open('image_depth','wb').write(w.out())
w=W(); w.header(5,6,'cam'); w.u32(480); w.u32(640); w.string('plumb_bob'); w.f64seq([0.0]*5)
for v in [600,0,320,0,600,240,0,0,1]: w.f64(v)
for v in [1,0,0,0,1,0,0,0,1]: w.f64(v)
for v in [600,0,320,0,0,600,240,0,0,0,1,0]: w.f64(v)
w.u32(1); w.u32(1); w.u32(0); w.u32(0); w.u32(0); w.u32(0); w.u8(0); open('camera_info','wb').write(w.out())
