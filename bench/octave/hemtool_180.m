% The MATLAB HEM package's 180-degree polarization model on a field sequence (run by
% bench/hem180_vs_hemtool.py under Octave, with the package's src/ on the path):
%   octave --no-gui -q --eval "hemtool_180('params.txt', 'fields.txt', 'out.txt')"
% params.txt: name value per line (evolution 1 = evol_180_relax, 0 = evol_180_norelax).
function hemtool_180(params_file, fields_file, out_file)
    fid = fopen(params_file);
    c = textscan(fid, '%s %f');
    fclose(fid);
    p = struct();
    for k = 1:numel(c{1})
        p.(c{1}{k}) = c{2}(k);
    end
    if p.relax
        p.evolution = 'evol_180_relax';
    else
        p.evolution = 'evol_180_norelax';
    end
    p = rmfield(p, 'relax');
    p.evaluation = 'eval_180_polarization';
    p.output_type = 'polarization';
    E = load(fields_file);
    hem = hemtool(p);
    P = hem.forward(hem, E);
    dlmwrite(out_file, P, 'precision', '%.17g');
end
