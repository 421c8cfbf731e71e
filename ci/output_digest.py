"""The digest of ci/output-digest.sh: SHA-256 of PNG frames, of every MCAP message payload (topic,
sequence, log time) and of trained PLYs. Attachments and metadata are listed on ATTACH and META
lines, so a comparison can leave them out."""
import hashlib, os, sys
from mcap.reader import make_reader

root = sys.argv[1]
for dirpath, dirs, files in sorted(os.walk(root)):
    dirs.sort()
    for f in sorted(files):
        p = os.path.join(dirpath, f)
        rel = os.path.relpath(p, root)
        if f.endswith('.png') or f.endswith('.ply'):
            print(rel, hashlib.sha256(open(p, 'rb').read()).hexdigest())
        elif f.endswith('.mcap'):
            with open(p, 'rb') as fh:
                r = make_reader(fh)
                for schema, ch, msg in r.iter_messages():
                    print(rel, ch.topic, msg.sequence, msg.log_time, hashlib.sha256(msg.data).hexdigest())
                for a in r.iter_attachments():
                    print('ATTACH', rel, a.name, hashlib.sha256(a.data).hexdigest())
                for m in r.iter_metadata():
                    print('META', rel, m.name, sorted(m.metadata.items()))
